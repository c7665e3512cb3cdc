"""M113-class tracked vehicle with a 4-DOF arm: the backend `mujoco.tracked` and its excitations
`tracked_maneuvers` and `arm_targets`."""

from plugins.tracked import arm_targets, backend, maneuvers  # noqa: F401
