"""The model: the T3KR's parameters (`robot`, Table 1), its kinematics and dynamics (eq. 1-11),
the pick-and-throw reference (`trajectory`, Fig. 2) and the desired motion per control step
(`reference`). Pure functions of the robot and the pose; nothing here knows a control law."""

from . import dynamics, kinematics, reference, robot, trajectory  # noqa: F401
