"""dcaljax: differentiable JAX simulator of the T3KR parallel robot doing pick-and-throw.

The public names below are imported on first use (PEP 562), so `import dcaljax` imports no
JAX and changes nothing in its configuration: a program installs its signal handlers, then
chooses its precision (the project's numbers are float64 ones: `dcaljax.use_x64()`, which the
command-line programs call through `dcaljax.cli.use_float64`) before JAX computes anything.
"""

from importlib import import_module as _import_module
from importlib.util import find_spec as _find_spec

_EXPORTS = {
    "precision": ("use_x64", "x64"),
    "model.robot": ("T3KR",),
    "model.kinematics": (
        "inverse_kinematics",
        "forward_kinematics",
        "jacobian",
        "jdot_qdot",
        "ik_jacobian",
        "ik_derivatives",
        "reachable",
    ),
    "model.dynamics": (
        "forward_dynamics",
        "inverse_dynamics",
        "total_energy",
        "mass_matrix",
        "regressor",
        "cartesian_forward_dynamics",
        "cartesian_energy",
        "cartesian_regressor",
    ),
    "model.trajectory": (
        "Task",
        "TaskPlan",
        "pick_and_throw",
        "task_plan",
        "scurve",
        "scurve_eval",
        "ballistic_flight",
    ),
    "sim.scenarios": ("Scenario", "scenario", "make_scenario"),
    "sim.controllers": ("paper_gains", "validate_gains"),
    "sim.simulation": ("simulate",),
    "sim.rollout": ("Rollout",),
    "sim.summary": ("Summary",),
    "studies.batch": ("simulate_batch",),
    "sim.metrics": (
        "rmse_cartesian",
        "rmse_cartesian_measured",
        "rmse_joint",
        "peak_torque",
        "saturation_fraction",
        "landing_error",
        "landing_points",
    ),
    "files.gains_file": ("load_gains", "load_schedule", "save_gains"),
    "devices": ("use_cpu_devices", "shard_batch"),
    "studies.paper_fit": ("PaperFit", "paper_fit"),
    "files.log_file": ("Log", "load_log", "save_log"),
    "files.scenario_file": ("load_robot", "load_scenario", "save_scenario"),
    "studies.montecarlo": ("sample_scenarios", "monte_carlo"),
}
_WHERE = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = ["__version__", *_WHERE]


def __getattr__(name):
    if name == "__version__":
        from .version import version

        value = version()
    elif name in _WHERE:
        value = getattr(_import_module(f".{_WHERE[name]}", __name__), name)
    elif not name.startswith("_") and _find_spec(f"{__name__}.{name}") is not None:
        value = _import_module(f".{name}", __name__)  # a submodule: dj.sim, dj.model, ...
    else:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    globals()[name] = value
    return value


def __dir__():
    return sorted({*globals(), *_WHERE})
