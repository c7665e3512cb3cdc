"""The `arm_fk` derived output: batched torch FK against Pinocchio and MuJoCo, float32, the plugin."""

from __future__ import annotations

import mujoco
import numpy as np
import pydantic
import pytest
import torch

import plugins.derived.arm_fk as arm_fk_module  # registers `arm_fk`
from abstractor import registry as reg
from abstractor.testing import DerivedContract
from plugins.derived.arm_fk import (
    LINK_NAMES,
    ArmFk,
    ArmFkParams,
    arm_geometry,
    arm_kinematics,
    pinocchio_model,
    pinocchio_tool_positions,
)
from plugins.tracked.arm import HOME, JOINTS, LINKS, LOWER, TOOL_LINK, TOOL_POS, UPPER, arm_only_xml
from plugins.tracked.m113 import ground_z_in_arm_base, hull_in_arm_base

TOL = 1e-6  # m, and for rotation-matrix entries


class TestArmFkContract(DerivedContract):
    plugin_name = "arm_fk"


def random_configurations(n: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).uniform(LOWER, UPPER, size=(n, len(JOINTS)))


def mujoco_poses(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """MuJoCo site poses: tool (n, 3), link-site positions (n, 7, 3) and rotations (n, 7, 3, 3)."""
    model = mujoco.MjModel.from_xml_string(arm_only_xml())
    data = mujoco.MjData(model)
    assert tuple(model.joint(k).name for k in range(model.njnt)) == JOINTS
    tool = np.empty((len(q), 3))
    position = np.empty((len(q), len(LINKS), 3))
    rotation = np.empty((len(q), len(LINKS), 3, 3))
    for n, row in enumerate(q):
        data.qpos[:] = row
        mujoco.mj_kinematics(model, data)
        tool[n] = data.site("tool").xpos
        for k, name in enumerate(LINK_NAMES):
            position[n, k] = data.site(name).xpos
            rotation[n, k] = data.site(name).xmat.reshape(3, 3)
    return tool, position, rotation


def pinocchio_link_poses(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pinocchio BODY-frame poses of the links: positions (n, 7, 3), rotations (n, 7, 3, 3)."""
    import pinocchio as pin

    model = pinocchio_model()
    data = model.createData()
    frames = [model.getFrameId(name, pin.FrameType.BODY) for name in LINK_NAMES]
    position = np.empty((len(q), len(LINKS), 3))
    rotation = np.empty((len(q), len(LINKS), 3, 3))
    for n, row in enumerate(q):
        pin.forwardKinematics(model, data, row)
        pin.updateFramePlacements(model, data)
        for k, frame in enumerate(frames):
            position[n, k] = data.oMf[frame].translation
            rotation[n, k] = data.oMf[frame].rotation
    return position, rotation


def test_registered_with_strict_params() -> None:
    info = reg.derived.get("arm_fk")
    assert info.obj is ArmFk and info.params is ArmFkParams
    derived = info.obj(info.params.model_validate({}), 0.02)
    assert derived.inputs() == ("shoulder_yaw", "shoulder_pitch", "elbow_pitch", "wrist_pitch")
    assert derived.outputs() == ("x", "y", "z")
    with pytest.raises(pydantic.ValidationError):
        ArmFkParams.model_validate({"point": "wrist"})
    with pytest.raises(pydantic.ValidationError):
        ArmFkParams.model_validate({"links": 3})


def test_geometry_read_from_pinocchio_matches_the_table() -> None:
    geometry = arm_geometry()
    jointed = [link for link in LINKS if link.joint is not None]
    np.testing.assert_array_equal(geometry.joint_parent, [-1, 0, 1, 2])
    np.testing.assert_allclose(geometry.joint_translation, [link.pos for link in jointed], atol=1e-12)
    np.testing.assert_allclose(geometry.joint_axis, [link.axis for link in jointed], atol=1e-12)
    np.testing.assert_allclose(geometry.joint_rotation, np.broadcast_to(np.eye(3), (4, 3, 3)), atol=1e-12)
    # The end effector and the fingers ride on the wrist joint, at their chained offsets.
    np.testing.assert_array_equal(geometry.link_joint, [0, 1, 2, 3, 3, 3, 3])
    np.testing.assert_allclose(
        geometry.link_translation[4:], [[0.2, 0, 0], [0.3, 0.05, 0], [0.3, -0.05, 0]], atol=1e-12
    )


def test_q_zero_and_home() -> None:
    kinematics = arm_kinematics()
    zero = kinematics(torch.zeros(1, 4, dtype=torch.float64))
    # At q = 0 every frame has the base's axes: the tool is the sum of the offsets down the chain.
    parent = {link.name: link for link in LINKS}
    stretched, name = np.array(TOOL_POS), TOOL_LINK
    while name in parent:
        stretched, name = stretched + parent[name].pos, parent[name].parent
    assert (
        stretched[0] > 2.4 and stretched[2] > 0.3
    )  # 0.9 + 1.2 + 0.2 + 0.18 m forward, the shoulder's height up
    torch.testing.assert_close(zero.tool, torch.tensor(stretched[None], dtype=torch.float64))
    np.testing.assert_allclose(pinocchio_tool_positions(np.zeros(4)), stretched, atol=TOL)
    q = np.stack([np.zeros(4), HOME])
    pose = kinematics(torch.tensor(q))
    tool, position, rotation = mujoco_poses(q)
    np.testing.assert_allclose(pose.tool.numpy(), tool, atol=TOL)
    np.testing.assert_allclose(pose.tool.numpy(), pinocchio_tool_positions(q), atol=TOL)
    np.testing.assert_allclose(pose.translation.numpy(), position, atol=TOL)
    np.testing.assert_allclose(pose.rotation.numpy(), rotation, atol=TOL)
    # HOME: the tool in front of the hull's front face, below the roof, above the ground.
    (_, _, _), (front, _, roof) = hull_in_arm_base()
    assert pose.tool[1, 0] > front + 0.5 and ground_z_in_arm_base() < pose.tool[1, 2] < roof


def test_random_configurations_against_pinocchio_and_mujoco() -> None:
    q = random_configurations(1000, seed=0)
    pose = arm_kinematics()(torch.tensor(q, dtype=torch.float64))
    assert pose.tool.shape == (1000, 3)
    assert pose.rotation.shape == (1000, len(LINKS), 3, 3) and pose.translation.shape == (1000, len(LINKS), 3)
    tool, position, rotation = mujoco_poses(q)
    pin_tool = pinocchio_tool_positions(q)
    pin_position, pin_rotation = pinocchio_link_poses(q)
    errors = {
        "tool vs MuJoCo": np.abs(pose.tool.numpy() - tool).max(),
        "tool vs Pinocchio": np.abs(pose.tool.numpy() - pin_tool).max(),
        "Pinocchio vs MuJoCo tool": np.abs(pin_tool - tool).max(),
        "link origins vs MuJoCo": np.abs(pose.translation.numpy() - position).max(),
        "link origins vs Pinocchio": np.abs(pose.translation.numpy() - pin_position).max(),
        "link rotations vs MuJoCo": np.abs(pose.rotation.numpy() - rotation).max(),
        "link rotations vs Pinocchio": np.abs(pose.rotation.numpy() - pin_rotation).max(),
    }
    print("arm_fk: largest errors over 1,000 configurations:", {k: f"{v:.1e}" for k, v in errors.items()})
    assert max(errors.values()) <= TOL, errors
    # The tool is TOOL_POS in the end-effector frame.
    ee = LINK_NAMES.index("end_effector")
    offset = pose.tool - pose.translation[:, ee]
    local = (pose.rotation[:, ee].transpose(-1, -2) @ offset[..., None])[..., 0]
    torch.testing.assert_close(local, torch.tensor(TOOL_POS, dtype=torch.float64).expand(1000, 3))


def test_float32_agrees_with_float64() -> None:
    q = torch.tensor(random_configurations(4096, seed=1), dtype=torch.float64)
    kinematics = arm_kinematics()
    reference = kinematics(q)
    single = kinematics(q.float())
    assert single.tool.dtype == torch.float32 and single.rotation.dtype == torch.float32
    assert (single.tool.double() - reference.tool).abs().max() <= 1e-4
    assert (single.translation.double() - reference.translation).abs().max() <= 1e-4


def test_step_is_stateless_fk_keeping_dtype_and_gradients() -> None:
    derived = reg.derived.get("arm_fk").obj(ArmFkParams(), 0.02)
    derived.reset(torch.full((3, 3), 7.0))  # ignored
    q = torch.tensor(random_configurations(3, seed=2), dtype=torch.float32, requires_grad=True)
    first = derived.step(q)
    assert first.dtype == torch.float32 and first.shape == (3, 3)
    reference = torch.tensor(pinocchio_tool_positions(q.detach().double().numpy()))
    torch.testing.assert_close(first.detach().double(), reference, atol=1e-5, rtol=0)
    torch.testing.assert_close(derived.step(q), first)  # no state carried between steps
    (grad,) = torch.autograd.grad(first.sum(), q, retain_graph=True)
    assert torch.isfinite(grad).all()
    (height,) = torch.autograd.grad(first[:, 2].sum(), q)
    assert height[:, 0].abs().max() == 0  # the yaw joint turns about z: it never moves the tool's height
    assert derived.outputs() == arm_fk_module.OUTPUTS


def test_misuse_is_reported() -> None:
    derived = ArmFk(ArmFkParams(), 0.02)
    with pytest.raises(ValueError, match=r"\(batch, 3\)"):
        derived.reset(torch.zeros(2, 4))
    with pytest.raises(ValueError, match=r"\(batch, 4\)"):
        derived.step(torch.zeros(2, 3))
