"""Automatic gain tuning: differentiate tracking RMSE through the closed-loop rollout (python -m tune.optimize)."""

from .parameterization import GainSpace, make_space, to_params, from_params  # noqa: F401
from .objective import Objective, METRICS, GRAD_MODES, build_tasks, truncate_task, training_keys, eval_keys  # noqa: F401
