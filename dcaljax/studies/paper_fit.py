"""The model calibrated against the paper's Table 3: `dj.paper_fit()`.

The values are the best fit of `python -m tune.calibrate` (docs/RESULTS.md section 8), which
searched the parameters the paper does not print (docs/MODEL.md) within admissible bounds,
every gain at Table 2. The default model (`dj.T3KR()`, `dj.scenario`) is not changed by it.
"""

from __future__ import annotations

from typing import NamedTuple

from ..sim import controllers as ctl
from ..model.robot import T3KR
from ..sim.scenarios import scenario

# Best fit (docs/RESULTS.md section 8). R, r (m), i_ip (kg m^2), noise_std (rad), vel_tau (s),
# eps (rad/s, the smooth-sign width of RISE and RDCAL-AG); I_act_factor: Table 1's I_act
# times 1 (joint side) or N^2 (rotor behind the reducer); I_arm_error; saturate (clip at
# N tau_max); units: "" (eq. 4 as printed) or "_nrm" (K on a normalised regressor); rise: the
# controller of adaptive RISE's adaptation law.
FIT = dict(
    R=0.40,
    r=0.05,
    i_ip=0.01482,
    noise_std=2.268e-6,
    vel_tau=4.104e-4,
    eps=0.08646,
    I_act_factor=1.0,
    I_arm_error=0.10,
    saturate=False,
    units="_nrm",
    rise="arise_r",
)


class PaperFit(NamedTuple):
    """robot; scenarios {"S1", "S2"}; laws {"dcal", "arise", "rdcal_ag"} -> the controller that
    simulates it; gains {law: Table 2's gains for that controller}.
    `dj.simulate(fit.robot, fit.laws[l], fit.gains[l], fit.scenarios[s], key)` is a cell of Table 3."""

    robot: T3KR
    scenarios: dict
    laws: dict
    gains: dict


def paper_fit() -> PaperFit:
    """The calibrated model of docs/RESULTS.md section 8 (a new object at each call)."""
    f = FIT
    base = T3KR()
    robot = base.replace(R=f["R"], r=f["r"], i_ip=f["i_ip"], I_act=base.I_act * f["I_act_factor"])
    scen = {
        s: scenario(
            s, noise_std=f["noise_std"], vel_tau=f["vel_tau"], I_arm_error=f["I_arm_error"], saturate=f["saturate"]
        )
        for s in ("S1", "S2")
    }
    laws = {"dcal": "dcal" + f["units"], "arise": f["rise"] + f["units"], "rdcal_ag": "rdcal_ag" + f["units"]}
    gains = {}
    for law, name in laws.items():
        g = ctl.paper_gains(name)
        if "eps" in g:
            g["eps"] = f["eps"]
        gains[law] = g
    return PaperFit(robot, scen, laws, gains)
