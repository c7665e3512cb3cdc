"""`se3_pose` against MuJoCo: a free-floating body under random wrenches, sampled at 100 Hz."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
import torch

from abstractor import registry as reg
from plugins.derived.se3_pose import INPUTS, OUTPUTS, SE3Pose, quat_exp, quat_multiply, quat_rotate

BODY = """
<mujoco>
  <option timestep="0.001" gravity="0 0 0" integrator="RK4"/>
  <worldbody>
    <body name="base" pos="0.3 -0.2 1.0" quat="0.9 0.1 0.3 -0.2">
      <freejoint/>
      <geom type="box" size="0.4 0.25 0.1" mass="12" contype="0" conaffinity="0"/>
    </body>
  </worldbody>
</mujoco>
"""
SAMPLE_DT = 0.01
SECONDS = 10.0


def simulate(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Body-frame velocities (vx, vy, vz, wx, wy, wz) and poses (x, y, z, qw, qx, qy, qz) at 100 Hz."""
    model = mujoco.MjModel.from_xml_string(BODY)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    body = model.body("base").id
    rng = np.random.default_rng(seed)
    substeps = round(SAMPLE_DT / model.opt.timestep)
    velocity, pose, frame = [], [], np.zeros(6)

    def sample() -> None:
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, body, frame, 1)  # local: [ω, v]
        velocity.append(np.concatenate((frame[3:], frame[:3])))
        pose.append(np.concatenate((data.xpos[body], data.xquat[body])))

    sample()
    for k in range(round(SECONDS / SAMPLE_DT)):
        if k % 50 == 0:  # a new random wrench every 0.5 s, in the world frame
            data.xfrc_applied[body] = np.concatenate((rng.normal(0, 20.0, 3), rng.normal(0, 0.5, 3)))
        for _ in range(substeps):
            mujoco.mj_step(model, data)
        sample()
    return np.array(velocity), np.array(pose)


def attitude_error_deg(q: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """The angle of the rotation between two attitudes, degrees."""
    dot = np.abs((q * truth).sum(axis=-1)).clip(max=1.0)
    return np.degrees(2 * np.arccos(dot))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_se3_pose_integrates_mujoco_body_velocities(seed: int) -> None:
    velocity, truth = simulate(seed)
    plugin = SE3Pose(reg.NoParams(), SAMPLE_DT)
    plugin.reset(torch.from_numpy(truth[:1]))
    out = [truth[0]]
    for t in range(1, len(velocity)):
        out.append(plugin.step(torch.from_numpy(velocity[t : t + 1]))[0].numpy())
    pose = np.array(out)
    travelled = np.linalg.norm(np.diff(truth[:, :3], axis=0), axis=1).sum()
    assert travelled > 5.0  # the wrenches move it: the bound below is not trivially met
    turned = attitude_error_deg(truth[-1, 3:], truth[0, 3:])
    assert turned > 30.0 and np.abs(velocity[:, 3:]).max() > 3.0  # tumbling at up to 3-5 rad/s
    position_error = np.linalg.norm(pose[:, :3] - truth[:, :3], axis=1).max()
    assert position_error <= 0.005 * travelled, (position_error, travelled)
    assert attitude_error_deg(pose[:, 3:], truth[:, 3:]).max() <= 1.0
    np.testing.assert_allclose(np.linalg.norm(pose[:, 3:], axis=1), 1.0, atol=1e-12)


def test_a_partial_reset_keeps_the_other_rows_history() -> None:
    """Rows a reset leaves at their pose integrate on as if it had not happened."""
    velocity, truth = simulate(0)
    batch = torch.from_numpy(np.stack([velocity, velocity], axis=1))  # (T, 2, 6): two identical bodies
    plugin, alone = SE3Pose(reg.NoParams(), SAMPLE_DT), SE3Pose(reg.NoParams(), SAMPLE_DT)
    plugin.reset(torch.from_numpy(np.stack([truth[0], truth[0]])))
    alone.reset(torch.from_numpy(truth[:1]))
    for t in range(1, 40):
        out = plugin.step(batch[t])
        expected = alone.step(batch[t, :1])
        if t == 20:  # row 1 restarts from the start pose, row 0 is handed its own pose back
            plugin.reset(torch.stack([out[0], torch.from_numpy(truth[0])]))
    torch.testing.assert_close(out[0], expected[0], atol=0, rtol=0)


def test_quaternion_helpers() -> None:
    torch.manual_seed(0)
    axis = torch.nn.functional.normalize(torch.randn(5, 3), dim=1)
    q = quat_exp(axis * 0.7)
    v = torch.randn(5, 3)
    # Rotating about the axis keeps the axis; a rotation preserves length; composing adds angles.
    torch.testing.assert_close(quat_rotate(q, axis), axis)
    torch.testing.assert_close(quat_rotate(q, v).norm(dim=1), v.norm(dim=1))
    torch.testing.assert_close(quat_multiply(q, q), quat_exp(axis * 1.4))
    torch.testing.assert_close(quat_exp(torch.zeros(1, 3)), torch.tensor([[1.0, 0.0, 0.0, 0.0]]))
    assert math.isclose(float(quat_exp(torch.tensor([[1e-9, 0.0, 0.0]]))[0, 1]), 5e-10, rel_tol=1e-6)


def test_bad_shapes_are_refused() -> None:
    plugin = SE3Pose(reg.NoParams(), SAMPLE_DT)
    assert plugin.inputs() == INPUTS and plugin.outputs() == OUTPUTS
    with pytest.raises(RuntimeError, match="call reset"):
        plugin.step(torch.zeros(1, 6))
    with pytest.raises(ValueError, match=r"\(batch, 7\)"):
        plugin.reset(torch.zeros(2, 3))
    plugin.reset(torch.zeros(1, 7))  # the zeros envs are built with: the identity attitude
    torch.testing.assert_close(plugin.step(torch.zeros(1, 6)), torch.tensor([[0.0, 0, 0, 1, 0, 0, 0]]))
    plugin.reset(torch.tensor([[0.0, 0, 0, 1, 0, 0, 0]]))
    with pytest.raises(ValueError, match=r"\(1, 6\)"):
        plugin.step(torch.zeros(2, 6))
