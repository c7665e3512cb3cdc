"""abstractor plugins for gymnasium's 2-link planar MuJoCo reacher (a third-party plugin distribution).

Importing this package registers them; it is the distribution's `abstractor.plugins` entry point
(the fingertip comes from the built-in `pinocchio_fk`, reading `model.reacher_xml()`):

- backend `reacher.mujoco` (`abstractor_reacher.backend`): the reacher, torque-controlled;
- excitation `reacher_torques` (`abstractor_reacher.excitation`): smooth random motor torques;
- task `reacher_reach` (`abstractor_reacher.task`): reach a goal point and hold the tip there.
"""

from abstractor_reacher import backend, excitation, task  # noqa: F401
