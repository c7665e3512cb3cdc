"""Behaviour of the reacher plugins in real MuJoCo: the model edit, FK against the simulator, the
excitation's data, and the task driven through abstractor's transfer machinery."""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from abstractor_reacher.backend import CATALOG, COMMANDS, ReacherBackend, ReacherParams
from abstractor_reacher.excitation import ReacherTorques, ReacherTorquesParams
from abstractor_reacher.model import GEAR, JOINT1_LIMIT, LINK0, LINK1, gymnasium_xml, reacher_xml
from abstractor_reacher.task import MODEL, ReacherReach

from abstractor import registry as reg
from abstractor.dynamics.projection import Projection
from abstractor.env.backend_provider import BackendProvider
from abstractor.env.build import build_backend, build_task, derived_plugins
from abstractor.env.references import Segment, record_references
from abstractor.env.task_env import TaskEnv
from abstractor.env.transfer import run_battery
from abstractor.spec import AbstractionSpec, load_spec

Policy = Callable[[torch.Tensor], torch.Tensor]
ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "specs" / "reacher.yaml"


def simulate(seed: int, commands: np.ndarray, params: ReacherParams | None = None) -> np.ndarray:
    """Catalog rows after the reset and after each command. Shape: (len(commands) + 1, len(CATALOG))."""
    backend = ReacherBackend(params or ReacherParams())
    sim = backend.make(backend.regime_params(), seed, 0.02)
    sim.reset()
    rows = [sim.read()]
    for command in commands:
        assert not sim.step(command).unstable
        rows.append(sim.read())
    sim.close()
    return np.stack(rows)


def column(name: str) -> int:
    return CATALOG.index(name)


# ------------------------------------------------------------------------------------------ model


def test_model_comes_from_gymnasium_and_is_edited() -> None:
    mujoco = pytest.importorskip("mujoco")
    assert '<body name="target"' in gymnasium_xml()
    model = mujoco.MjModel.from_xml_string(reacher_xml())
    assert (model.nq, model.nv, model.nu) == (2, 2, 2)
    assert mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "target") == -1
    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base")
    arm = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "body0")
    assert model.body_parentid[arm] == base and model.body_parentid[base] == 0
    np.testing.assert_allclose(model.body_pos[arm], [0, 0, 0.01])
    np.testing.assert_allclose(model.actuator_gear[:, 0], GEAR)


def fk_plugin() -> Any:
    """The spec's `tip` entry: the built-in `pinocchio_fk` on the backend's generated MJCF."""
    info = reg.derived.get("pinocchio_fk")
    return info.obj(
        info.params.model_validate({"model": MODEL, "points": {"tip": {"frame": "fingertip"}}}), 0.02
    )


def test_fk_matches_mujoco() -> None:
    rng = np.random.default_rng(0)
    commands = rng.uniform(-0.3, 0.3, (100, 2))
    rows = simulate(5, commands)
    q = rows[:, [column("reacher.q.joint0"), column("reacher.q.joint1")]]
    tip = rows[:, [column("reacher.tip.x"), column("reacher.tip.y")]]
    plugin = fk_plugin()
    assert plugin.inputs() == ("joint0", "joint1") and plugin.outputs() == ("x", "y", "z")
    for dtype, atol in ((torch.float64, 1e-12), (torch.float32, 1e-6)):
        fk = plugin.step(torch.as_tensor(q, dtype=dtype))
        np.testing.assert_allclose(fk[:, :2].double().numpy(), tip, atol=atol)
        np.testing.assert_allclose(fk[:, 2].double().numpy(), 0.01, atol=atol)  # the plane of motion
    radius = np.linalg.norm(tip, axis=1)
    assert (radius <= LINK0 + LINK1 + 1e-9).all()


def test_fk_of_known_configurations() -> None:
    z = torch.tensor([[0.0, 0.0], [math.pi / 2, 0.0], [0.0, math.pi / 2]], dtype=torch.float64)
    expected = torch.tensor([[LINK0 + LINK1, 0.0], [0.0, LINK0 + LINK1], [LINK0, LINK1]], dtype=torch.float64)
    torch.testing.assert_close(fk_plugin().step(z)[:, :2], expected)


# ---------------------------------------------------------------------------------------- backend


def test_starts_are_seeded_at_rest() -> None:
    starts = np.stack([simulate(seed, np.zeros((0, 2)))[0] for seed in range(20)])
    q0, q1 = starts[:, column("reacher.q.joint0")], starts[:, column("reacher.q.joint1")]
    assert len(np.unique(q0.round(6))) == 20 and (np.abs(q0) <= math.pi).all()
    assert (np.abs(q1) <= 2.5).all()
    assert (starts[:, [column("reacher.qd.joint0"), column("reacher.qd.joint1")]] == 0).all()
    np.testing.assert_array_equal(simulate(3, np.zeros((0, 2)))[0], starts[3])
    zero = simulate(3, np.zeros((0, 2)), ReacherParams(random_start=False))[0]
    assert zero[column("reacher.q.joint0")] == 0 and zero[column("reacher.q.joint1")] == 0


def test_torque_joint_wrap_and_limit() -> None:
    # Full positive torque on both motors: joint0 spins (reported wrapped), joint1 runs into its limit.
    rows = simulate(1, np.full((150, 2), 1.0))
    np.testing.assert_allclose(rows[1:, column("reacher.tau.joint0")], GEAR)
    q0 = rows[:, column("reacher.q.joint0")]
    assert (q0 >= -math.pi).all() and (q0 < math.pi).all()
    assert np.abs(np.diff(q0)).max() > math.pi  # it wrapped at least once
    q1 = rows[:, column("reacher.q.joint1")]
    # MuJoCo's soft limit: an overshoot of about 0.1 rad at full torque, then it holds the joint there.
    assert q1.max() < JOINT1_LIMIT + 0.2 and abs(q1[-1] - JOINT1_LIMIT) < 0.01
    assert rows[-1, column("reacher.limit")] == 1.0


def test_a_blow_up_reset_by_mujoco_is_an_unstable_step() -> None:
    import mujoco

    backend = ReacherBackend(ReacherParams())
    sim = backend.make(backend.regime_params(), 0, 0.02)
    sim.reset()
    assert not sim.step(np.array([0.3, -0.2])).unstable
    sim.data.qvel[0] = 1e12  # type: ignore[attr-defined]  # MuJoCo resets the data: the state read is finite
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(lambda message: None)  # not to stderr and MUJOCO_LOG.TXT
    try:
        info = sim.step(np.array([0.3, -0.2]))
    finally:
        mujoco.set_mju_user_warning(previous)
    assert info.unstable and info.reason == "MuJoCo reset a non-finite or huge state (bad qvel)"
    assert np.isfinite(sim.read()).all()


def test_render_top_down() -> None:
    backend = ReacherBackend(ReacherParams())
    sim = backend.make(backend.regime_params(), 0, 0.02)
    sim.reset()
    try:
        frames = [sim.render(320, 240), sim.render(960, 640)]  # wider than the MJCF's 640 px buffer
    except Exception as exc:  # no GL context on this machine (MUJOCO_GL=egl needs EGL)
        pytest.skip(f"MuJoCo cannot render here: {exc}")
    finally:
        sim.close()
    assert frames[0].shape == (240, 320, 3) and frames[1].shape == (640, 960, 3)
    assert frames[1].dtype == np.uint8 and frames[1].std() > 0


# ------------------------------------------------------------------------------------- excitation


def test_excitation_families_and_bounded_speeds() -> None:
    excitation = ReacherTorques(ReacherTorquesParams())
    families: dict[str, list[float]] = {}
    for seed in range(16):
        maneuver = excitation.episode(np.random.default_rng(seed), COMMANDS, 0.02)
        assert maneuver.commands.shape == (150, 2)
        assert np.abs(maneuver.commands).max() <= 0.3 + 1e-12
        rows = simulate(seed, maneuver.commands)
        speed = np.abs(rows[:, [column("reacher.qd.joint0"), column("reacher.qd.joint1")]]).max()
        families.setdefault(maneuver.family, []).append(float(speed))
        assert np.ptp(rows[:, column("reacher.tip.x")]) > 0.01  # the tip moves: informative data
    assert set(families) == {"doublets", "smooth"}
    assert max(max(v) for v in families.values()) < 20.0  # the task's max_speed bounds the policy there


def test_doublets_end_near_rest() -> None:
    # One doublet per joint, then rest: the joints brake themselves (up to the joint damping).
    params = ReacherTorquesParams(families=("doublets",), duration_s=0.8, doublet_s=(0.4, 0.4), rest_s=0.0)
    maneuver = ReacherTorques(params).episode(np.random.default_rng(2), COMMANDS, 0.02)
    commands = np.concatenate([maneuver.commands[:20], np.zeros((10, 2))])
    rows = simulate(0, commands, ReacherParams(start_q1=0.5))
    qd = rows[:, [column("reacher.qd.joint0"), column("reacher.qd.joint1")]]
    peak, final = np.abs(qd).max(axis=0), np.abs(qd[-1])
    assert (final < 0.35 * peak).all(), (peak, final)


# ------------------------------------------------------------------------------------------- task


def ik_policy(obs: torch.Tensor, max_ctrl: float = 0.3) -> torch.Tensor:
    """A model-based joint-space PD to the goal's inverse kinematics, written on the observation."""
    q = torch.atan2(obs[:, 2:4], obs[:, 0:2])
    qd = obs[:, 4:6] * 10.0
    goal = obs[:, 6:8] * 0.2
    r2 = (goal**2).sum(dim=1)
    elbow = torch.acos(((r2 - LINK0**2 - LINK1**2) / (2 * LINK0 * LINK1)).clamp(-1, 1))
    elbow = torch.where(q[:, 1] < 0, -elbow, elbow)  # keep the current elbow side
    shoulder = torch.atan2(goal[:, 1], goal[:, 0]) - torch.atan2(
        LINK1 * torch.sin(elbow), LINK0 + LINK1 * torch.cos(elbow)
    )
    error = torch.stack([shoulder, elbow], dim=1) - q
    error = torch.atan2(torch.sin(error), torch.cos(error))
    u = 0.5 * error - 0.1 * qd
    return torch.atanh((u / max_ctrl).clamp(-0.999, 0.999))


def zero_policy(obs: torch.Tensor) -> torch.Tensor:
    return torch.zeros(obs.shape[0], 2)


@pytest.fixture(scope="module")
def spec() -> AbstractionSpec:
    return load_spec(SPEC, "smoke")


@pytest.fixture(scope="module")
def projection(spec: AbstractionSpec) -> Projection:
    return Projection(
        state_names=tuple(c.name for c in spec.state),
        state_signals=tuple(c.signal for c in spec.state),
        circular=tuple(CATALOG[c.signal].circular for c in spec.state),
        action_names=tuple(c.name for c in spec.action),
        action_signals=tuple(c.signal for c in spec.action),
        action_low=(-1.0, -1.0),
        action_high=(1.0, 1.0),
        context_codes={"plane": ()},
    )


@pytest.fixture(scope="module")
def starts(spec: AbstractionSpec, projection: Projection) -> list[Segment]:
    derived = derived_plugins(spec, projection)
    return record_references(spec, build_backend(spec), projection, derived, "plane", 12, 5, 9, seed=7)


def battery(
    spec: AbstractionSpec, projection: Projection, starts: list[Segment], policy: Policy
) -> tuple[ReacherReach, list[dict[str, Any]]]:
    """The task on `starts` in MuJoCo (evaluation goals of seed 3) and one episode per start."""
    provider = BackendProvider(
        spec, build_backend(spec), projection, derived_plugins(spec, projection), ("plane",), len(starts)
    )
    task = build_task(
        spec, provider.layout, starts, len(starts), {"evaluation": True, "seed": 3, "max_steps": 75}
    )
    assert isinstance(task, ReacherReach)
    env = TaskEnv(task, provider, auto_reset=False)
    episodes = run_battery(env, policy, starts)
    provider.close()
    return task, episodes


def test_ik_controller_reaches_and_holds_goals_in_mujoco(
    spec: AbstractionSpec, projection: Projection, starts: list[Segment], tmp_path: Path
) -> None:
    task, episodes = battery(spec, projection, starts, ik_policy)
    summary = task.summarize_battery("goals", episodes)["plane"]
    assert summary["goals"] == 12
    assert summary["successes"] >= 10, summary
    assert summary["median_final_distance"] < 0.01 and summary["median_final_speed"] < 0.5
    for episode in episodes:
        assert episode["status"] == "completed" and episode["steps"] == 75
        assert len(episode["path"]) == 76 and episode["closest_distance"] <= episode["final_distance"] + 1e-12
        radius = np.linalg.norm(episode["goal"])
        assert 0.05 - 1e-6 <= radius <= 0.19 + 1e-6
    _, idle = battery(spec, projection, starts, zero_policy)
    idle_summary = task.summarize_battery("goals", idle)["plane"]
    assert idle_summary["successes"] <= 1 < summary["successes"]
    figures = type(task).figures("goals", episodes, {"plane": summary}, tmp_path)
    assert all(path.is_file() for path in figures)


def test_rewards_favour_reaching(
    spec: AbstractionSpec, projection: Projection, starts: list[Segment]
) -> None:
    returns = {}
    for name, policy in (("ik", ik_policy), ("idle", zero_policy)):
        provider = BackendProvider(
            spec, build_backend(spec), projection, derived_plugins(spec, projection), ("plane",), len(starts)
        )
        task = build_task(spec, provider.layout, starts, len(starts), {"evaluation": True, "max_steps": 40})
        env = TaskEnv(task, provider, auto_reset=False)
        total = torch.zeros(len(starts))
        obs = env.obs.clone()
        for _ in range(40):
            obs, reward, *_ = env.step(policy(obs))
            total += reward
        returns[name] = total
        provider.close()
    assert (returns["ik"] > returns["idle"]).float().mean() >= 0.9


def test_evaluation_goals_are_deterministic(
    spec: AbstractionSpec, projection: Projection, starts: list[Segment]
) -> None:
    provider = BackendProvider(
        spec, build_backend(spec), projection, derived_plugins(spec, projection), ("plane",), len(starts)
    )
    goals = []
    for _ in range(2):
        task = build_task(spec, provider.layout, starts, len(starts), {"evaluation": True, "seed": 11})
        assert isinstance(task, ReacherReach)
        task.reset(torch.arange(len(starts)), provider)
        goals.append(task.goal.clone())
        distance = torch.linalg.vector_norm(task.goal - task.start_point[torch.arange(len(starts))], dim=1)
        assert (distance >= 0.05 - 1e-6).all()
    provider.close()
    torch.testing.assert_close(goals[0], goals[1])
    assert task.batteries()[1].overrides == {"max_steps": 2 * task.max_steps}


# ---------------------------------------------------------------------------------- distribution


def test_entry_point_declared_and_loaded() -> None:
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert pyproject["project"]["entry-points"]["abstractor.plugins"] == {"reacher": "abstractor_reacher"}
    names = {"backend": "reacher.mujoco", "excitation": "reacher_torques", "task": "reacher_reach"}
    for kind, name in names.items():
        assert name in reg.registry(kind)
    try:
        dist = metadata.distribution("abstractor-reacher")
    except metadata.PackageNotFoundError:
        pytest.skip("abstractor-reacher is not installed (plugins registered by import)")
    assert reg.backends.get("reacher.mujoco").origin == f"abstractor-reacher {dist.version}"
