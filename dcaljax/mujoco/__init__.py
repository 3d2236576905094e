"""The T3KR as an independent MuJoCo multibody model (docs/MODEL.md, *MuJoCo plant*).

    from dcaljax.mujoco import mjcf, state, exact
    m = mjcf.model(robot, "paper")                  # or "full"; hardware=scenario for its effects
    mjcf.set_payload(m, 0.05)                       # kg, at a pick; 0 at a release
    qpos, qvel = state.assemble(robot, m, X, Xd)    # a consistent state from the platform's
    a = exact.forward(robot, m, X, Xd, tau)         # exact constrained accelerations (a.Xdd, a.qdd)
    tau = exact.inverse(robot, m, X, Xd, Xdd)       # the torques of a platform motion

Needs the `mujoco` package (imported here, not by `import dcaljax`) and JAX in float64.
"""

from . import exact, mjcf, state
from .exact import forward, inverse
from .mjcf import mjcf as generate, model, set_payload
from .state import assemble, connect_residual, joint_angles, platform, rotor_angles

__all__ = [
    "exact",
    "mjcf",
    "state",
    "generate",
    "model",
    "set_payload",
    "assemble",
    "forward",
    "inverse",
    "platform",
    "joint_angles",
    "rotor_angles",
    "connect_residual",
]
