"""M113-class tracked vehicle with a 4-DOF arm (`mujoco.tracked`)."""
