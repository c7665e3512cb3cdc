"""`pinocchio_fk` and `abstractor.contracts.kinematics`: any arm's FK from a URDF or MJCF file, against MuJoCo.

Two arms, each given as an MJCF and a URDF file: the tracked vehicle's 4-DOF arm (shipped under
`plugins/tracked/assets/`, equal to what its backend generates) and a UR5-class 6-DoF arm with rotated
joint placements and fixed tool links (`tests/assets/arm6.*`). MuJoCo's site positions of the MJCF are
the reference for both files of an arm.
"""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch

import plugins.derived.pinocchio_fk  # noqa: F401  (registers `pinocchio_fk`)
from abstractor import registry as reg
from abstractor.contracts.kinematics import resolve_model_path, rotation_to_quaternion, tree_from_file
from abstractor.errors import UsageError
from abstractor.testing import DerivedContract
from plugins.derived.pinocchio_fk import PinocchioFkParams
from plugins.tracked.arm import arm_only_xml
from plugins.tracked.urdf import arm_urdf
from tests.conftest import ROOT

ASSETS = ROOT / "tests" / "assets"
TRACKED_MJCF = "package://plugins.tracked/assets/tracked_arm.xml"
TRACKED_URDF = "package://plugins.tracked/assets/tracked_arm.urdf"
TRACKED_POINTS = {
    **{name: (name, (0.0, 0.0, 0.0)) for name in ("shoulder", "biceps", "elbow", "wrist", "end_effector")},
    **{name: (name, (0.0, 0.0, 0.0)) for name in ("finger_left", "finger_right")},
    "tool": ("end_effector", (0.18, 0.0, 0.0)),
}
ARM6_POINTS = {
    name: (name, (0.0, 0.0, 0.0))
    for name in (
        "shoulder_link",
        "upper_arm_link",
        "forearm_link",
        "wrist_1_link",
        "wrist_2_link",
        "wrist_3_link",
    )
} | {"tool0": ("tool0", (0.0, 0.0, 0.0)), "tool_tip": ("tool_tip", (0.0, 0.0, 0.0))}


def _plugin(model: str, points: dict[str, tuple[str, tuple[float, float, float]]], orientation: bool = False):
    params = PinocchioFkParams.model_validate(
        {
            "model": model,
            "points": {k: {"frame": f, "offset": list(o)} for k, (f, o) in points.items()},
            "orientation": orientation,
        },
        strict=False,
    )
    return reg.derived.get("pinocchio_fk").obj(params, 0.02)


def _mujoco_sites(mjcf: Path, names: list[str], q: np.ndarray, joints: tuple[str, ...]):
    """MuJoCo's site positions and orientations (w, x, y, z) at each configuration of `q` (joint order `joints`)."""
    model = mujoco.MjModel.from_xml_path(str(mjcf))
    data = mujoco.MjData(model)
    address = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, j)] for j in joints]
    sites = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, n) for n in names]
    positions = np.empty((len(q), len(names), 3))
    quaternions = np.empty((len(q), len(names), 4))
    for i, row in enumerate(q):
        data.qpos[address] = row
        mujoco.mj_kinematics(model, data)
        positions[i] = data.site_xpos[sites]
        for k, site in enumerate(sites):
            mujoco.mju_mat2Quat(quaternions[i, k], data.site_xmat[site])
    quaternions *= np.where(quaternions[..., :1] < 0, -1.0, 1.0)
    return positions, quaternions


def _random_q(plugin, n: int = 1000) -> np.ndarray:
    c = plugin.tree.constants
    rng = np.random.default_rng(0)
    return rng.uniform(c.lower, c.upper, size=(n, len(c.joints)))


CASES = [
    pytest.param(TRACKED_MJCF, "tracked_arm.xml", TRACKED_POINTS, id="tracked-mjcf"),
    pytest.param(TRACKED_URDF, "tracked_arm.xml", TRACKED_POINTS, id="tracked-urdf"),
    pytest.param(str(ASSETS / "arm6.xml"), "arm6.xml", ARM6_POINTS, id="arm6-mjcf"),
    pytest.param(str(ASSETS / "arm6.urdf"), "arm6.xml", ARM6_POINTS, id="arm6-urdf"),
]


@pytest.mark.parametrize(("model", "mjcf", "points"), CASES)
def test_pinocchio_fk_matches_mujoco_sites(model: str, mjcf: str, points: dict) -> None:
    """Every point within 1e-9 m of MuJoCo's site over 1,000 random configurations in float64."""
    plugin = _plugin(model, points)
    q = _random_q(plugin)
    reference = (
        ROOT / "plugins" / "tracked" / "assets" / mjcf if mjcf.startswith("tracked") else ASSETS / mjcf
    )
    sites = list(points)  # MuJoCo's sites are named as the points
    expected, _ = _mujoco_sites(reference, sites, q, plugin.inputs())
    out = plugin.step(torch.tensor(q, dtype=torch.float64)).numpy().reshape(len(q), len(sites), 3)
    error = np.abs(out - expected).max()
    print(f"{model}: largest position error over 1,000 configurations {error:.1e} m")
    assert error < 1e-9


@pytest.mark.parametrize("model", [str(ASSETS / "arm6.xml"), str(ASSETS / "arm6.urdf")])
def test_orientation_matches_mujoco(model: str) -> None:
    """With `orientation`, each point's frame quaternion equals MuJoCo's site quaternion (w ≥ 0) to 1e-9."""
    points = {k: ARM6_POINTS[k] for k in ("wrist_3_link", "tool_tip")}
    plugin = _plugin(model, points, orientation=True)
    assert plugin.outputs()[:7] == tuple(f"wrist_3_link.{c}" for c in ("x", "y", "z", "qw", "qx", "qy", "qz"))
    q = _random_q(plugin, 300)
    _, expected = _mujoco_sites(ASSETS / "arm6.xml", list(points), q, plugin.inputs())
    out = plugin.step(torch.tensor(q)).numpy().reshape(len(q), 2, 7)
    assert np.abs(out[..., 3:] - expected).max() < 1e-9


def test_shipped_tracked_arm_files_are_what_the_backend_generates() -> None:
    """`plugins/tracked/assets/tracked_arm.{xml,urdf}` are the arm the backend builds, byte for byte."""
    assert resolve_model_path(TRACKED_MJCF).read_text(encoding="utf-8") == arm_only_xml()
    assert resolve_model_path(TRACKED_URDF).read_text(encoding="utf-8") == arm_urdf()


def test_float32_and_joint_order() -> None:
    """float32 stays within 1e-5 m of float64; a KinematicTree in another joint order gives the same frames."""
    plugin = _plugin(str(ASSETS / "arm6.urdf"), ARM6_POINTS)
    q = torch.tensor(_random_q(plugin, 200))
    out64 = plugin.step(q)
    out32 = plugin.step(q.float())
    assert out32.dtype == torch.float32
    assert (out32.double() - out64).abs().max() < 1e-5
    joints = plugin.inputs()
    reordered = tree_from_file(ASSETS / "arm6.urdf", ["tool_tip"], joints=joints[::-1])
    same = tree_from_file(ASSETS / "arm6.urdf", ["tool_tip"])
    torch.testing.assert_close(reordered(q.flip(1)).translation, same(q).translation)
    quaternion = rotation_to_quaternion(same(q).rotation)
    torch.testing.assert_close(quaternion.norm(dim=-1), torch.ones(len(q), 1, dtype=torch.float64))


def test_fixed_joints_leave_the_input() -> None:
    """A joint held by `fixed` is no input, and the point is where it is with that joint at the value."""
    params = {"model": str(ASSETS / "arm6.urdf"), "points": {"tip": {"frame": "tool_tip"}}}
    free = reg.derived.get("pinocchio_fk").obj(PinocchioFkParams.model_validate(params, strict=False), 0.02)
    held = reg.derived.get("pinocchio_fk").obj(
        PinocchioFkParams.model_validate({**params, "fixed": {"wrist_3": 0.7}}, strict=False), 0.02
    )
    assert held.inputs() == free.inputs()[:5]
    q = torch.tensor(_random_q(free, 50))
    q[:, 5] = 0.7
    torch.testing.assert_close(held.step(q[:, :5]), free.step(q))


def test_bad_models_say_what_is_wrong(tmp_path: Path) -> None:
    """A missing file, an unknown package, an unknown frame and a continuous joint each raise one clear error."""
    with pytest.raises(UsageError, match="no such file"):
        resolve_model_path("no/such/arm.urdf")
    with pytest.raises(UsageError, match="no Python package 'no_such_package'"):
        resolve_model_path("package://no_such_package/arm.urdf")
    with pytest.raises(UsageError, match=r"no frame 'gripper'.*tool_tip"):
        _plugin(str(ASSETS / "arm6.urdf"), {"g": ("gripper", (0.0, 0.0, 0.0))})
    continuous = tmp_path / "wheel.urdf"
    continuous.write_text(
        '<robot name="w"><link name="a"/><link name="b"/><joint name="spin" type="continuous">'
        '<parent link="a"/><child link="b"/><axis xyz="0 0 1"/></joint></robot>'
    )
    with pytest.raises(UsageError, match="joint 'spin' has nq = 2"):
        tree_from_file(continuous, ["b"])


class TestPinocchioFkContract(DerivedContract):
    """The derived-plugin contract on the 6-DoF arm's tool tip."""

    plugin_name = "pinocchio_fk"
    params = {"model": str(ASSETS / "arm6.urdf"), "points": {"tip": {"frame": "tool_tip"}}}
