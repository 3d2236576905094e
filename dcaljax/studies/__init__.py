"""The studies built on the simulator: batched runs sharded over the devices (`batch`), Monte
Carlo robustness studies (`montecarlo`, draws in `sampling`), the paper's Table 3 and figures
(`paper`, `plots`), the model calibration against Table 3 (`calibration`, its result
`paper_fit`) and identification of a plant from run logs (`identification`,
`identification_stats`, `closed_loop`)."""
