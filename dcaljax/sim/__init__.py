"""The simulator: the scenarios (`scenarios`: S1, S2 and their hardware twins), the control laws
(`controllers`, eq. 12-14), the plant (`plant`: RK4, delay, current loop, elastic joints,
encoder), the public closed-loop step and `simulate` (`simulation`), and the metrics read from a
run (`metrics`, eq. 15-16)."""

from . import controllers, metrics, plant, scenarios, simulation  # noqa: F401
