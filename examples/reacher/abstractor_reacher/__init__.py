"""abstractor plugins for gymnasium's 2-link planar MuJoCo reacher (a third-party plugin distribution).

Importing this package registers them; it is the distribution's `abstractor.plugins` entry point:

- backend `reacher.mujoco` (`abstractor_reacher.backend`): the reacher, torque-controlled;
- excitation `reacher_torques` (`abstractor_reacher.excitation`): smooth random motor torques;
- derived `reacher_fk` (`abstractor_reacher.kinematics`): fingertip (x, y) by Pinocchio-built FK;
- task `reacher_reach` (`abstractor_reacher.task`): reach a goal point and hold the tip there.
"""

from abstractor_reacher import backend, excitation, kinematics, task  # noqa: F401
