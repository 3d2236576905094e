"""The gain tuner's programs: `python -m tune.optimize` (tuning), `python -m tune.calibrate` (the
model against Table 3) and `python -m tune.identify` (a plant from run logs). Their library is
`dcaljax.tuning`; these modules parse options, write files and report."""
