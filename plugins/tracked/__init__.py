"""M113-class tracked vehicle with a 4-DOF arm (`mujoco.tracked`)."""

from plugins.tracked import backend  # noqa: F401
