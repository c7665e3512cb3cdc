"""Physics checks of the MuJoCo tracked-vehicle backend `mujoco.tracked` (short real simulations)."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco
import numpy as np
import pytest

from abstractor.testing import BackendContract
from plugins.tracked import arm, mjcf
from plugins.tracked.backend import (
    CATALOG,
    COMMANDS,
    StepInfo,
    TrackedBackend,
    TrackedParams,
    TrackedRegime,
    TrackedSim,
)
from plugins.tracked.m113 import HULL_MAX, M113, MOUNT, G

SPEC = M113()


class TestDriveContract(BackendContract):
    plugin_name = "mujoco.tracked"
    params = {"settle_s": 0.2}
    steps = 10


class TestReachContract(BackendContract):
    plugin_name = "mujoco.tracked"
    params = {"settle_s": 0.2}
    regime = {"mode": "reach"}
    steps = 10


def make(mode: str = "drive", sample_dt: float = 0.02, settle_s: float = 1.0) -> TrackedSim:
    sim = TrackedBackend(TrackedParams(settle_s=settle_s)).make(TrackedRegime(mode=mode), 0, sample_dt)  # type: ignore[arg-type]
    assert isinstance(sim, TrackedSim)
    sim.reset()
    return sim


def command(
    steering: float = 0.0, throttle: float = 0.0, braking: float = 0.0, q: np.ndarray = arm.HOME
) -> np.ndarray:
    """A command vector in catalog order."""
    values = {"driver.steering": steering, "driver.throttle": throttle, "driver.braking": braking}
    values |= {f"arm.q_cmd.{joint}": float(q[i]) for i, joint in enumerate(arm.JOINTS)}
    return np.array([values[name] for name in COMMANDS.names])


def run(sim: TrackedSim, cmd: np.ndarray, seconds: float) -> tuple[np.ndarray, list[StepInfo]]:
    """Hold `cmd` until `seconds` pass or the episode ends; the signals after every step. Shape: (steps, n)."""
    rows, infos = [], []
    for _ in range(round(seconds / sim.sample_dt)):
        info = sim.step(cmd)
        assert not info.unstable, info.reason
        rows.append(sim.read())
        infos.append(info)
        if info.terminated:
            break
    return np.array(rows), infos


def col(rows: np.ndarray, name: str) -> np.ndarray:
    return rows[..., CATALOG.index(name)]


def arm_cols(rows: np.ndarray, kind: str) -> np.ndarray:
    return np.stack([col(rows, f"arm.{kind}.{joint}") for joint in arm.JOINTS], axis=-1)


def vertical_contact_force(sim: TrackedSim) -> float:
    """Sum of the world-z contact forces on the treads (ground on vehicle), N."""
    m, d = sim.model, sim.data
    total, frame_force = 0.0, np.zeros(6)
    for i in range(d.ncon):
        contact = d.contact[i]
        mujoco.mj_contactForce(m, d, i, frame_force)
        world = contact.frame.reshape(3, 3).T @ frame_force[:3]
        total += world[2] if contact.geom1 == 0 else -world[2]  # geom 0 is the ground
    return total


def test_model_mass_matches_the_m113_data_plus_the_arm() -> None:
    sim = make(settle_s=0.2)
    arm_mass = sum(link.mass for link in arm.LINKS)
    assert abs(SPEC.total_mass - 11343) < 5  # digest: total mass ≈ 11 343 kg
    assert sim.model.body_mass.sum() == pytest.approx(SPEC.total_mass + arm_mass, rel=1e-9)


def test_at_rest_the_ground_carries_the_weight_at_the_design_ride_height() -> None:
    sim = make()
    forces = []
    for _ in range(25):
        info = sim.step(command(braking=1.0))
        assert not info.unstable and not info.terminated
        forces.append(vertical_contact_force(sim))
    weight = sim.model.body_mass.sum() * G
    assert abs(np.mean(forces) / weight - 1) < 0.02
    rows = sim.read()
    assert abs(col(rows, "chassis.pos.z") - 0.58) < 0.05
    assert abs(col(rows, "chassis.pitch")) < 0.01 and abs(col(rows, "chassis.roll")) < 0.01
    assert abs(col(rows, "chassis.vel_body.x")) < 0.01


def test_straight_drive_goes_straight_with_little_slip() -> None:
    sim = make()
    rows, _ = run(sim, command(throttle=0.5), 4.0)
    last = rows[-25:]
    vx = col(last, "chassis.vel_body.x")
    assert vx.mean() > 2.0
    assert np.abs(col(last, "chassis.ang_vel_body.z")).max() < 0.01
    assert np.abs(col(last, "chassis.vel_body.y")).max() < 0.05
    # Both sprockets turn at the belt speed of the ground speed (1-3 % drive slip), with equal torque.
    belt = col(last, "track.left.omega") * SPEC.sprocket_radius
    assert np.all((belt / vx > 1.0) & (belt / vx < 1.03))
    np.testing.assert_allclose(col(last, "track.left.omega"), col(last, "track.right.omega"), rtol=1e-3)
    np.testing.assert_allclose(col(last, "track.left.torque"), col(last, "track.right.torque"), rtol=1e-3)
    assert col(last, "track.left.torque").min() > 0


@pytest.mark.parametrize("steering", [0.6, -0.6])
def test_skid_steer_turns_towards_the_steering_sign(steering: float) -> None:
    sim = make()
    run(sim, command(throttle=0.6), 3.0)
    rows, _ = run(sim, command(steering=steering, throttle=0.8), 3.0)
    yaw_rate = col(rows[-25:], "chassis.ang_vel_body.z").mean()
    assert np.sign(yaw_rate) == np.sign(steering) and abs(yaw_rate) > 0.05, yaw_rate
    # The inner track gets less torque than the outer one (scaled by 1 - |s|, and braked above 0.5).
    inner, outer = ("left", "right") if steering > 0 else ("right", "left")
    assert (col(rows, f"track.{inner}.torque") < col(rows, f"track.{outer}.torque")).all()


def test_full_steering_turns_nearly_on_the_spot() -> None:
    sim = make()
    rows, _ = run(sim, command(steering=1.0, throttle=1.0), 4.0)
    last = rows[-25:]
    assert col(last, "chassis.ang_vel_body.z").mean() > 0.4
    assert np.abs(col(last, "chassis.vel_body.x")).max() < 2.0
    assert np.abs(col(last, "track.left.omega")).max() < 0.5  # the inner track is braked


def test_braking_from_speed_stops_the_vehicle() -> None:
    sim = make()
    cruise, _ = run(sim, command(throttle=0.8), 4.0)
    assert col(cruise, "chassis.vel_body.x")[-1] > 3.0
    braking, _ = run(sim, command(braking=1.0), 4.0)
    assert col(braking[:5], "track.left.torque").max() < -1000  # the brakes hold against the motion
    last = braking[-50:]
    assert np.abs(col(last, "track.left.omega")).max() < 0.05
    assert np.abs(col(last, "track.right.omega")).max() < 0.05
    assert np.ptp(col(last, "chassis.pos.x")) < 0.1  # it has stopped (it still rocks on its springs)


def test_top_speed_at_full_throttle() -> None:
    sim = make()
    rows, _ = run(sim, command(throttle=1.0), 40.0)
    vx = col(rows, "chassis.vel_body.x")
    assert 14.0 < vx[-1] < 20.0, vx[-1]
    assert vx[-1] - vx[-250] < 0.25  # the last 5 s: at the governor, hardly accelerating any more


def test_drive_mode_ignores_arm_commands_and_reports_home() -> None:
    sim = make(settle_s=0.2)
    rows, _ = run(sim, command(throttle=0.3, q=arm.UPPER - 0.1), 0.5)
    np.testing.assert_array_equal(arm_cols(rows, "q"), np.tile(arm.HOME, (len(rows), 1)))
    assert not arm_cols(rows, "qd").any() and not arm_cols(rows, "tau").any()
    assert not col(rows, "arm.contacts").any()
    np.testing.assert_allclose(arm_cols(rows, "q_cmd")[-1], arm.UPPER - 0.1)  # reported as commanded


def arm_only_tool(q: np.ndarray) -> np.ndarray:
    """The tool position of the arm-only model (base at the origin) at `q`. Shape: (3,)."""
    model = mujoco.MjModel.from_xml_string(arm.arm_only_xml())
    data = mujoco.MjData(model)
    data.qpos[:] = q
    mujoco.mj_kinematics(model, data)
    return np.asarray(data.site_xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool")])


def tool(rows: np.ndarray) -> np.ndarray:
    return np.stack([col(rows, f"arm.tool.{axis}") for axis in "xyz"], axis=-1)


def test_tool_at_home_matches_the_arm_only_model() -> None:
    drive = make(settle_s=0.2)
    rows, _ = run(drive, command(steering=0.5, throttle=1.0), 1.0)  # the hull moves; the arm frame with it
    np.testing.assert_allclose(tool(rows[-1]), arm_only_tool(arm.HOME), rtol=0, atol=1e-9)
    reach = make("reach", settle_s=0.2)
    reach.data.qpos[reach.arm_qpos] = arm.HOME
    mujoco.mj_forward(reach.model, reach.data)
    np.testing.assert_allclose(tool(reach.read()), arm_only_tool(arm.HOME), rtol=0, atol=1e-9)


def test_tool_signal_is_the_tool_site_in_the_arm_base_frame() -> None:
    sim = make("reach", settle_s=0.2)
    rows, infos = run(sim, command(q=np.array([0.7, 0.5, -1.2, 0.3])), 0.6)
    assert not infos[-1].terminated
    d = sim.data
    base = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_BODY, "arm_base")
    site = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_SITE, "tool")
    world = d.xpos[base] + d.xmat[base].reshape(3, 3) @ tool(rows[-1])
    np.testing.assert_allclose(world, d.site_xpos[site], atol=1e-12)
    np.testing.assert_allclose(tool(rows[-1]), arm_only_tool(arm_cols(rows[-1], "q")), atol=1e-9)
    # The arm base sits at the mount on the hull roof, the chassis at its design ride height.
    np.testing.assert_allclose(d.xpos[base], np.add(MOUNT, (0.0, 0.0, SPEC.ride_height)), atol=1e-12)
    # On the roof, near its front edge.
    assert MOUNT[2] == HULL_MAX[2] and HULL_MAX[0] - 0.2 < MOUNT[0] < HULL_MAX[0]


def test_reach_pd_tracks_the_target_with_gravity_sag() -> None:
    sim = make("reach")
    after_reset = sim.read()
    assert np.abs(arm_cols(after_reset, "q") - arm.HOME).max() < 0.15
    np.testing.assert_allclose(arm_cols(after_reset, "q_cmd"), arm.HOME)
    target = np.array([0.8, 0.3, -0.8, 0.4])
    rows, infos = run(sim, command(q=target), 2.0)
    assert not any(info.terminated for info in infos)
    q, qd, tau = arm_cols(rows[-1], "q"), arm_cols(rows[-1], "qd"), arm_cols(rows[-1], "tau")
    assert np.abs(q - target).max() < 0.15
    assert q[1] < target[1]  # the shoulder sags under the arm's weight
    assert np.abs(qd).max() < 0.05
    assert (np.abs(arm_cols(rows, "tau")) <= arm.TORQUE_LIMIT + 1e-9).all()
    # At rest the PD torque holds the sag: τ = KP·(q_cmd - q) - KD·q̇.
    np.testing.assert_allclose(tau, arm.KP * (target - q) - arm.KD * qd, atol=1.0)
    # The vehicle does not move in reach mode.
    assert np.abs(rows[:, [CATALOG.index(f"chassis.vel_body.{a}") for a in "xyz"]]).max() == 0.0


@pytest.mark.parametrize(
    ("target", "link"),
    [
        (np.array([0.0, 0.0, -2.4, 0.0]), "finger"),  # forearm folded back: the fingers hit the hull front
        (np.array([0.0, -1.3, 0.4, 0.0]), "biceps"),  # shoulder pitched fully down: the biceps cuts the edge
    ],
)
def test_commanding_the_arm_into_the_hull_ends_with_a_contact(target: np.ndarray, link: str) -> None:
    sim = make("reach", settle_s=0.2)
    rows, infos = run(sim, command(q=target), 3.0)
    assert infos[-1].terminated and not infos[-1].unstable
    assert infos[-1].reason.startswith("contact: hull-") and link in infos[-1].reason, infos[-1].reason
    assert col(rows[-1], "arm.contacts") >= 1
    assert not col(rows[:-1], "arm.contacts").any()


def test_reaching_down_in_front_ends_on_the_ground() -> None:
    sim = make("reach", settle_s=0.2)
    rows, infos = run(sim, command(q=np.array([0.0, -0.8, -0.77, 0.0])), 3.0)  # the forearm hanging down
    assert infos[-1].terminated and infos[-1].reason.startswith("contact: ground-"), infos[-1].reason
    assert tool(rows[-1])[0] > HULL_MAX[0] - MOUNT[0]  # in front of the hull


def test_the_tool_reaches_below_the_ground_in_front_of_the_hull() -> None:
    """Some pose within the joint limits puts the tool below the ground in front of the hull with no arm
    box touching the hull or a tread (contacts with the ground ignored): low goals in front are reachable."""
    model = mujoco.MjModel.from_xml_string(mjcf.tracked_xml(SPEC, "reach", 0.002))
    data = mujoco.MjData(model)
    address = [model.jnt_qposadr[model.joint(joint).id] for joint in arm.JOINTS]
    site = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tool")
    ground = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "ground")
    lowest = np.inf
    for pitch in np.linspace(arm.LOWER[1], 0.0, 27):
        for elbow in np.linspace(arm.LOWER[2], arm.UPPER[2], 29):
            for wrist in np.linspace(-0.4, 0.4, 5):
                data.qpos[address] = [0.0, pitch, elbow, wrist]
                mujoco.mj_forward(model, data)
                z = float(data.site_xpos[site, 2])
                if z >= lowest or data.site_xpos[site, 0] <= HULL_MAX[0]:  # the chassis frame is at x = 0
                    continue
                contacts = data.contact[: data.ncon]
                if not any(c.dist < 0 and ground not in (c.geom1, c.geom2) for c in contacts):
                    lowest = z
    print(f"mujoco.tracked: lowest hull-free tool height in front of the hull {lowest:.3f} m (ground 0)")
    assert lowest < -0.1, lowest  # below the ground plane, z = 0


def test_commanding_a_joint_to_its_limit_ends_with_joint_limit() -> None:
    sim = make("reach", settle_s=0.2)
    q = arm.HOME.copy()
    q[0] = arm.UPPER[0]
    rows, infos = run(sim, command(q=q), 3.0)
    assert infos[-1].terminated and infos[-1].reason == "joint limit: shoulder_yaw"
    assert col(rows[-1], "arm.q.shoulder_yaw") >= arm.UPPER[0] - 1e-3
    assert (col(rows[:-1], "arm.q.shoulder_yaw") < arm.UPPER[0] - 1e-3).all()


def test_non_finite_state_huge_speed_and_rollover_are_unstable() -> None:
    sim = make(settle_s=0.2)
    sim.data.qvel[0] = np.nan
    warnings: list[str] = []
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(warnings.append)  # MuJoCo would otherwise write MUJOCO_LOG.TXT
    try:
        info = sim.step(command())
    finally:
        mujoco.set_mju_user_warning(previous)
    assert info.unstable and info.reason.startswith("MuJoCo reset a non-finite") and warnings
    sim = make(settle_s=0.2)
    sim.data.qvel[0] = 2e3
    info = sim.step(command())
    assert info.unstable and "|qvel|" in info.reason
    sim = make(settle_s=0.2)
    sim.data.qpos[3:7] = [np.cos(0.65), np.sin(0.65), 0.0, 0.0]  # rolled by 1.3 rad
    sim.data.qpos[2] = 3.0
    info = sim.step(command())
    assert info.unstable and info.reason.startswith("rollover")


def test_reset_restores_the_initial_state() -> None:
    sim = make(settle_s=0.2)
    first = sim.read()
    run(sim, command(steering=0.7, throttle=1.0), 1.0)
    sim.reset()
    np.testing.assert_array_equal(sim.read(), first)


def test_sample_dt_must_be_a_multiple_of_the_physics_step() -> None:
    with pytest.raises(ValueError, match="whole multiple"):
        TrackedBackend(TrackedParams()).make(TrackedRegime(), 0, 0.003)


def test_render_gives_an_rgb_frame() -> None:
    if not os.environ.get("DISPLAY") and os.environ.get("MUJOCO_GL") not in ("egl", "osmesa"):
        pytest.skip("no OpenGL context (set MUJOCO_GL=egl)")
    for mode in ("drive", "reach"):
        frame = make(mode, settle_s=0.2).render(64, 48)
        assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8 and frame.std() > 1
