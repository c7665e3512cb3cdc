"""Floating-base FK: a `pinocchio_fk` arm whose base pose is an `se3_pose` entry's output, against MuJoCo.

The arm is `tests/assets/arm6.xml` (a fixed-base 6-DoF arm for Pinocchio); MuJoCo gets the same arm
with a free joint on its root body, floating without gravity.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import mujoco
import numpy as np
import pytest
import torch

from abstractor import registry as reg
from abstractor.env.derived_chain import integrate_all, resolve_derived, step_derived
from abstractor.errors import UsageError
from abstractor.spec import load_spec
from plugins.derived.pinocchio_fk import BASE_INPUTS, PinocchioFk, PinocchioFkParams
from tests.conftest import ROOT

ARM = ROOT / "tests" / "assets" / "arm6.xml"
JOINTS = ("shoulder_pan", "shoulder_lift", "elbow", "wrist_1", "wrist_2", "wrist_3")
VELOCITIES = ("vx", "vy", "vz", "wx", "wy", "wz")
SAMPLE_DT = 0.01


def floating_xml() -> str:
    """arm6 with a free joint and a heavy box on its root, no gravity, joints damped."""
    xml = ARM.read_text()
    root = '<body name="root" pos="0 0 0">'
    assert root in xml
    xml = xml.replace(root, root + '\n      <freejoint/>\n      <geom type="box" size="0.3 0.2 0.1" mass="20" '
                      'contype="0" conaffinity="0"/>')  # fmt: skip
    xml = xml.replace('<compiler angle="radian"/>', '<compiler angle="radian"/>\n  <option timestep="0.001" '
                      'gravity="0 0 0" integrator="RK4"/>\n  <default><joint damping="0.5"/></default>')  # fmt: skip
    return xml


def fk(orientation: bool) -> PinocchioFk:
    params = PinocchioFkParams(model=str(ARM), points={"tip": {"frame": "tool_tip"}},
                               orientation=orientation, floating_base=True)  # fmt: skip
    return PinocchioFk(params, SAMPLE_DT)


def test_the_inputs_start_with_the_base_pose() -> None:
    assert fk(False).inputs() == (*BASE_INPUTS, *JOINTS)
    assert fk(True).outputs() == ("x", "y", "z", "qw", "qx", "qy", "qz")


def test_world_points_compose_the_base_pose_with_the_arm_to_1e_9() -> None:
    model = mujoco.MjModel.from_xml_string(floating_xml())
    data = mujoco.MjData(model)
    rng = np.random.default_rng(3)
    site, body = model.site("tool_tip").id, model.body("tool_tip").id
    inputs, truth = [], []
    for _ in range(1000):
        quat = rng.normal(size=4)
        data.qpos[:3] = rng.uniform(-5, 5, 3)
        data.qpos[3:7] = quat / np.linalg.norm(quat)
        data.qpos[7:] = rng.uniform(-3, 3, 6)
        mujoco.mj_kinematics(model, data)
        inputs.append(data.qpos.copy())
        quat_truth = data.xquat[body].copy()
        truth.append(np.concatenate([data.site_xpos[site], quat_truth]))
    out = fk(True).step(torch.tensor(np.array(inputs))).numpy()
    truth_array = np.array(truth)
    np.testing.assert_allclose(out[:, :3], truth_array[:, :3], rtol=0, atol=1e-9)
    sign = np.sign((out[:, 3:] * truth_array[:, 3:]).sum(axis=1, keepdims=True))  # q and −q: one attitude
    np.testing.assert_allclose(sign * out[:, 3:], truth_array[:, 3:], rtol=0, atol=1e-9)


def simulate(seed: int, seconds: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """The root's body-frame velocities and the joint angles (T, 12), and the tool tip's world position
    (T, 3), at 100 Hz, under random wrenches on the root and random joint torques."""
    model = mujoco.MjModel.from_xml_string(floating_xml())
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    root, site = model.body("root").id, model.site("tool_tip").id
    rng = np.random.default_rng(seed)
    frame, channels, tip = np.zeros(6), [], []

    def sample() -> None:
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, root, frame, 1)  # local: [ω, v]
        channels.append(np.concatenate([frame[3:], frame[:3], data.qpos[7:]]))
        tip.append(data.site_xpos[site].copy())

    sample()
    for k in range(round(seconds / SAMPLE_DT)):
        if k % 50 == 0:  # new random loads every 0.5 s
            data.xfrc_applied[root] = np.concatenate([rng.normal(0, 60.0, 3), rng.normal(0, 1.5, 3)])
            data.qfrc_applied[6:] = rng.normal(0, 0.3, 6)
        for _ in range(round(SAMPLE_DT / model.opt.timestep)):
            mujoco.mj_step(model, data)
        sample()
    return np.array(channels), np.array(tip)


def sections() -> dict[str, SimpleNamespace]:
    """A spec's derived entries: the base pose integrated, the tool tip on it."""
    base = {name: f"pose.{name.removeprefix('base.')}" for name in BASE_INPUTS}
    return {
        "pose": SimpleNamespace(plugin="se3_pose", params={}, inputs={v: v for v in VELOCITIES}),
        "tip": SimpleNamespace(
            plugin="pinocchio_fk",
            inputs={**base, **{j: j for j in JOINTS}},
            params={"model": str(ARM), "points": {"tip": {"frame": "tool_tip"}}, "floating_base": True},
        ),
    }


@pytest.mark.parametrize("seed", [0, 1])
def test_a_floating_arm_tool_tip_from_integrated_base_velocities(seed: int) -> None:
    channels, tip = simulate(seed)
    plugins = resolve_derived(sections(), [*VELOCITIES, *JOINTS], SAMPLE_DT)
    z = torch.from_numpy(channels)
    out = integrate_all(plugins, z, torch.zeros(len(z), 0, dtype=torch.float64))
    travelled = np.linalg.norm(np.diff(tip, axis=0), axis=1).sum()
    assert travelled > 5.0 and np.abs(channels[:, 3:6]).max() > 1.0  # it moves and turns
    error = np.linalg.norm(out["tip"].numpy()[1:] - tip[1:], axis=1).max()
    assert error <= 0.005 * travelled, (error, travelled)
    # The chain in a provider's step (one state at a time) gives the same tip.
    for plugin, _ in plugins.values():
        plugin.reset(torch.zeros(1, len(plugin.outputs()), dtype=torch.float64))
    stepped = [step_derived(plugins, z[t : t + 1], {"pose": torch.float64, "tip": torch.float64})["tip"][0]
               for t in range(1, len(z))]  # fmt: skip
    torch.testing.assert_close(torch.stack(stepped), out["tip"][1:], rtol=0, atol=1e-12)


def test_an_input_from_a_later_or_unknown_entry_is_refused() -> None:
    reordered = dict(reversed(list(sections().items())))
    with pytest.raises(UsageError, match=r"input 'base\.x' names 'pose\.x', neither a channel nor an output"):
        resolve_derived(reordered, [*VELOCITIES, *JOINTS], SAMPLE_DT)
    assert reg.derived.get("pinocchio_fk").params is PinocchioFkParams


def test_a_spec_chains_an_se3_pose_into_a_floating_arm(tmp_path: Path) -> None:
    """The wiring through a spec: `spec validate` accepts inputs naming an earlier entry's outputs (the
    toy cart's channels stand in for a floating base's velocities), and the chain resolves to them."""
    bad = (ROOT / "tests" / "specs" / "bad" / "derived_input_from_a_later_entry.yaml").read_text()
    head, tip = bad.split("  tip:\n")
    tip, pose = tip.split("  pose:")
    good = tmp_path / "chained.yaml"
    good.write_text(head.replace("../good/toy.yaml", str(ROOT / "tests/specs/good/toy.yaml")).replace(
        "# expect", "# was"
    ) + "  pose:" + pose + "  tip:\n" + tip)  # fmt: skip
    spec = load_spec(good)
    assert list(spec.derived) == ["heading", "pose", "tip"]
    channels = [*(c.name for c in spec.state), *(c.name for c in spec.action)]
    plugins = resolve_derived(spec.derived, channels, spec.sample_dt)
    pose_columns = len(channels) + len(plugins["heading"][0].outputs()) + np.arange(7)
    assert plugins["tip"][1][:7] == pose_columns.tolist()
