"""The gain tuner's library: the loss through the closed loop, its risk and constraint, the gain
space, the methods and their loop, the training and held-out scenario families, the held-out
validation and the stability margins (`python -m tune.optimize` is its program)."""

from .objective import GRAD_MODES, METRICS, Objective, build_tasks, eval_keys, training_keys, truncate_task  # noqa: F401
from .parameterization import GainSpace, from_params, make_space, to_params  # noqa: F401
