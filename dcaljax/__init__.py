"""dcaljax: differentiable JAX simulator of the T3KR parallel robot doing pick-and-throw."""
import os as _os

import jax as _jax

if _os.environ.get("DCALJAX_X64", "1") != "0":  # float64 by default; DCALJAX_X64=0 keeps JAX's f32 default
    _jax.config.update("jax_enable_x64", True)

from .robot import T3KR  # noqa: E402
from .kinematics import (inverse_kinematics, forward_kinematics, jacobian, jdot_qdot, ik_jacobian,  # noqa: E402
                         ik_derivatives, reachable)
from .dynamics import (forward_dynamics, inverse_dynamics, total_energy, mass_matrix, regressor,  # noqa: E402
                       cartesian_forward_dynamics, cartesian_energy, cartesian_regressor)
from .trajectory import Task, TaskPlan, pick_and_throw, task_plan, scurve, scurve_eval, ballistic_flight  # noqa: E402
from .scenarios import Scenario, scenario, make_scenario  # noqa: E402
from .controllers import paper_gains, validate_gains  # noqa: E402
from .simulation import Rollout, Summary, simulate  # noqa: E402
from .batch import simulate_batch  # noqa: E402
from .metrics import (rmse_cartesian, rmse_joint, peak_torque, saturation_fraction, landing_error,  # noqa: E402
                      landing_points)
from .gainsio import load_gains, load_schedule, save_gains  # noqa: E402
from .devices import use_cpu_devices, shard_batch  # noqa: E402
from .fit import PaperFit, paper_fit  # noqa: E402
from .logs import Log, load_log, save_log  # noqa: E402
from .scenario_io import load_robot, load_scenario, save_scenario  # noqa: E402


def __getattr__(name):
    # Imported lazily, so that `python -m dcaljax.montecarlo` does not find it already imported.
    if name in ("sample_scenarios", "monte_carlo"):
        from . import montecarlo
        return getattr(montecarlo, name)
    raise AttributeError(f"module 'dcaljax' has no attribute {name!r}")
