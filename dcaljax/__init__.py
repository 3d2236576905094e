"""dcaljax: differentiable JAX simulator of the T3KR parallel robot doing pick-and-throw.

Importing it changes nothing in JAX's configuration: a program that wants the project's
float64 numbers calls `dcaljax.use_x64()` first thing (`dcaljax.precision`).
"""
from .precision import use_x64, x64
from .robot import T3KR
from .kinematics import (inverse_kinematics, forward_kinematics, jacobian, jdot_qdot, ik_jacobian,
                         ik_derivatives, reachable)
from .dynamics import (forward_dynamics, inverse_dynamics, total_energy, mass_matrix, regressor,
                       cartesian_forward_dynamics, cartesian_energy, cartesian_regressor)
from .trajectory import Task, TaskPlan, pick_and_throw, task_plan, scurve, scurve_eval, ballistic_flight
from .scenarios import Scenario, scenario, make_scenario
from .controllers import paper_gains, validate_gains
from .simulation import Rollout, Summary, simulate
from .batch import simulate_batch
from .metrics import (rmse_cartesian, rmse_joint, peak_torque, saturation_fraction, landing_error,
                      landing_points)
from .gainsio import load_gains, load_schedule, save_gains
from .devices import use_cpu_devices, shard_batch
from .fit import PaperFit, paper_fit


def __getattr__(name):
    # Imported lazily, so that `python -m dcaljax.montecarlo` does not find it already imported.
    if name in ("sample_scenarios", "monte_carlo"):
        from . import montecarlo
        return getattr(montecarlo, name)
    raise AttributeError(f"module 'dcaljax' has no attribute {name!r}")
