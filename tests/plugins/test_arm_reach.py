"""The `arm_reach` task on a first-order-lag arm, with the real FK and the real `fk_box_clearance` shield,
and for a few steps on the real reach-mode simulator.

The lag provider moves each joint a fraction `alpha` of the way to its setpoint per model step
(q̇ the finite difference) and places the tool by `pinocchio_fk`; the synthetic segments are recorded with
the same model, so a warm start is exactly the segment's state at sample history − 1.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from abstractor import registry as reg
from abstractor.contracts.task import Battery
from abstractor.dynamics.projection import Projection
from abstractor.env.backend_provider import BackendProvider
from abstractor.env.build import build_backend, build_shield, build_task, derived_plugins
from abstractor.env.learn import history_length, reference_length
from abstractor.env.provider import Layout, Provider, WarmStart
from abstractor.env.references import Segment, integrate_all, record_references
from abstractor.env.task_env import TaskEnv
from abstractor.env.transfer import run_battery
from abstractor.errors import UsageError
from abstractor.spec import load_spec
from plugins.derived.pinocchio_fk import PinocchioFk, PinocchioFkParams
from plugins.shields.fk_clearance import FkBoxClearance
from plugins.shields.fk_clearance_params import FkBoxClearanceParams
from plugins.tasks.arm_reach import ArmReach, ArmReachParams
from plugins.tracked.arm import HOME, JOINTS, LOWER, TOOL_LINK, TOOL_POS, UPPER
from plugins.tracked.kinematics import MODEL, arm_kinematics, shield_params, task_params
from tests.conftest import ROOT
from tests.plugins.test_fk_shield import ONTO_THE_HULL

STATE = (*JOINTS, *(f"{j}_rate" for j in JOINTS))
ACTION = tuple(f"{j}_cmd" for j in JOINTS)
LAYOUT = Layout(STATE, ACTION, {"ee": ("x", "y", "z")}, ("reach",))
DT = 0.02
SEG_HISTORY, SEG_LENGTH = 5, 3
NUM_ENVS = 4
MAX_DELTA = torch.tensor([0.05, 0.04, 0.04, 0.04])
SETPOINT_LOW = torch.tensor(LOWER, dtype=torch.float32) + 0.15
SETPOINT_HIGH = torch.tensor(UPPER, dtype=torch.float32) - 0.15


def fk() -> PinocchioFk:
    points = {"tool": {"frame": TOOL_LINK, "offset": list(TOOL_POS)}}
    return PinocchioFk(PinocchioFkParams.model_validate({"model": MODEL, "points": points}, strict=False), DT)


def lag_step(q: torch.Tensor, command: torch.Tensor, alpha: float) -> torch.Tensor:
    """One model step of the lag arm: [q, q̇] of the next state. (n, 4), (n, 4) → (n, 8)."""
    q_next = q + alpha * (command.double() - q)
    return torch.cat([q_next, (q_next - q) / DT], dim=1)


class LagProvider(Provider):
    """The lag arm for `num_envs` envs; optional disturbances and a fake contact signal.

    Attributes:
        q_bias: Added to q after every step. Shape: (num_envs, 4).
        contacts: Returned as the raw signal "arm.contacts" when set. Shape: (num_envs,).
    """

    def __init__(self, num_envs: int, alpha: float = 0.5) -> None:
        self.layout, self.num_envs, self.dt, self.device = LAYOUT, num_envs, DT, torch.device("cpu")
        self.alpha = alpha
        self.z = torch.zeros(num_envs, len(STATE), dtype=torch.float64)
        self.derived = {"ee": torch.zeros(num_envs, 3, dtype=torch.float64)}
        self.regime = torch.zeros(num_envs, dtype=torch.long)
        self.failed = torch.zeros(num_envs, dtype=torch.bool)
        self.ended = torch.zeros(num_envs, dtype=torch.bool)
        self.q_bias = torch.zeros(num_envs, 4, dtype=torch.float64)
        self.contacts: torch.Tensor | None = None
        self.fk = fk()

    def reset(self, env_ids: torch.Tensor, warm: WarmStart) -> None:
        self.z[env_ids] = warm.z[:, -1].double()
        self.regime[env_ids] = warm.regime
        self.derived["ee"][env_ids] = warm.derived["ee"].double()

    def step(self, action: torch.Tensor) -> None:
        self.z.copy_(lag_step(self.z[:, :4], action, self.alpha))
        self.z[:, :4] += self.q_bias
        self.derived["ee"].copy_(self.fk.step(self.z[:, :4]))

    def signal(self, name: str) -> torch.Tensor | None:
        return self.contacts if name == "arm.contacts" else None


def make_segment(seed: int) -> Segment:
    """A recording of the lag arm under smooth commands around HOME."""
    g = torch.Generator().manual_seed(seed)
    total = SEG_HISTORY + SEG_LENGTH
    phase = 2 * math.pi * torch.rand(4, generator=g, dtype=torch.float64)
    t = torch.arange(total, dtype=torch.float64)[:, None] * DT
    a = torch.tensor(HOME)[None, :] + 0.2 * torch.sin(3.0 * t + phase)
    rows = [torch.cat([a[0], torch.zeros(4, dtype=torch.float64)])[None]]
    for k in range(total - 1):
        rows.append(lag_step(rows[-1][:, :4], a[k : k + 1], 0.5))
    z = torch.cat(rows)
    derived = integrate_all({"ee": (fk(), [0, 1, 2, 3])}, z, a)
    return Segment(
        "reach", seed, SEG_HISTORY, z, a, derived, a[: SEG_HISTORY - 1].clone(), f"synthetic {seed}"
    )


SEGMENTS = [make_segment(seed) for seed in range(3)]


def shield() -> FkBoxClearance:
    return FkBoxClearance(FkBoxClearanceParams.model_validate(shield_params()))


def make_task(num_envs: int = NUM_ENVS, **overrides: object) -> ArmReach:
    params = ArmReachParams.model_validate(task_params(**overrides))
    return ArmReach(params, LAYOUT, SEGMENTS, num_envs, DT, torch.device("cpu"))


def make_env(
    num_envs: int = NUM_ENVS,
    with_shield: bool = False,
    alpha: float = 0.5,
    auto_reset: bool = True,
    **overrides: object,
) -> tuple[TaskEnv, ArmReach, LagProvider]:
    task, provider = make_task(num_envs, **overrides), LagProvider(num_envs, alpha)
    return TaskEnv(task, provider, shield() if with_shield else None, auto_reset), task, provider


def test_registered_with_a_26_d_observation() -> None:
    info = reg.tasks.get("arm_reach")
    assert info.obj is ArmReach and info.obj.uses_shield
    for with_shield in (False, True):
        env, task, _ = make_env(with_shield=with_shield)
        assert task.n_obs == 26 and task.n_actions == 4
        assert env.obs.shape == (NUM_ENVS, 26) and env.obs.dtype == torch.float32
        for _ in range(3):
            obs, reward, *_ = env.step(torch.randn(NUM_ENVS, 4))
            assert obs.shape == (NUM_ENVS, 26) and torch.isfinite(obs).all() and torch.isfinite(reward).all()


def test_warm_start_initial_setpoint_and_observation_terms() -> None:
    guard = shield()
    env, task, provider = make_env(with_shield=True)
    h = SEG_HISTORY
    for e, k in enumerate(task.segment.tolist()):
        torch.testing.assert_close(provider.z[e], SEGMENTS[k].z[h - 1])
        torch.testing.assert_close(task.setpoint[e], SEGMENTS[k].a[h - 2].float())
    obs, q = env.obs, provider.z[:, :4].float()
    mid, half = (SETPOINT_LOW + SETPOINT_HIGH) / 2, (SETPOINT_HIGH - SETPOINT_LOW) / 2 + 0.15
    tool = provider.derived["ee"].float()
    torch.testing.assert_close(obs[:, 0:4], (q - mid) / half)
    torch.testing.assert_close(obs[:, 4:8], provider.z[:, 4:].float() / 2.0)
    torch.testing.assert_close(obs[:, 8:12], (task.setpoint - mid) / half)
    torch.testing.assert_close(obs[:, 12:15], task.goal / 2.0)
    torch.testing.assert_close(obs[:, 15:18], tool / 2.0)
    torch.testing.assert_close(obs[:, 18:21], (task.goal - tool) / 0.5)
    torch.testing.assert_close(obs[:, 21], guard.observation(q))
    assert (obs[:, 22:26] == 0).all()  # no action yet
    # Without a shield the clearance observation is 0.
    assert (make_env()[0].obs[:, 21] == 0).all()


def test_a_recorded_setpoint_into_the_hull_restarts_from_the_state_under_a_shield() -> None:
    s = SEGMENTS[0]
    a = s.a.clone()
    a[SEG_HISTORY - 2] = torch.tensor(ONTO_THE_HULL, dtype=torch.float64)
    bad = Segment("reach", 0, SEG_HISTORY, s.z, a, s.derived, None, "into the hull")
    q = s.z[SEG_HISTORY - 1, :4].float()
    for guard, expected in ((None, torch.tensor(ONTO_THE_HULL).float()), (shield(), q)):
        task = ArmReach(
            ArmReachParams.model_validate(task_params()), LAYOUT, [bad], 1, DT, torch.device("cpu")
        )
        env = TaskEnv(task, LagProvider(1), guard)
        torch.testing.assert_close(task.setpoint[0], torch.clamp(expected, SETPOINT_LOW, SETPOINT_HIGH))
        _, _, _, _, extras = env.step(torch.zeros(1, 4))
        assert extras["metrics"]["rejected"].tolist() == [0.0]


def test_setpoint_accumulates_tanh_steps_and_stays_inside_the_limits() -> None:
    env, task, _ = make_env(max_steps=500)
    previous = task.setpoint.clone()
    raw = torch.full((NUM_ENVS, 4), 0.3)
    env.step(raw)
    expected = torch.minimum(previous + math.tanh(0.3) * MAX_DELTA, SETPOINT_HIGH)
    torch.testing.assert_close(task.setpoint, expected)
    torch.testing.assert_close(env.last_action, expected)  # the model's action is the setpoint
    torch.testing.assert_close(env.obs[:, 22:26], torch.full((NUM_ENVS, 4), math.tanh(0.3)))
    for sign in (1.0, -1.0):
        for _ in range(120):
            before = task.setpoint.clone()
            env.step(torch.full((NUM_ENVS, 4), 10.0 * sign))
            step = (task.setpoint - before).abs()
            assert (step <= MAX_DELTA + 1e-6).all()
            assert ((task.setpoint >= SETPOINT_LOW - 1e-6) & (task.setpoint <= SETPOINT_HIGH + 1e-6)).all()
        bound = SETPOINT_HIGH if sign > 0 else SETPOINT_LOW
        torch.testing.assert_close(task.setpoint, bound.expand(NUM_ENVS, 4))


def test_the_shield_holds_the_setpoint_before_the_hull_and_penalizes() -> None:
    """Pitching the shoulder down from HOME swings the forearm towards the hull's front: the shield stops it."""
    guard = shield()
    env, task, _ = make_env(num_envs=1, with_shield=True, max_steps=500, terminate_on_collision=False)
    raw = torch.tensor([[0.0, -10.0, 0.0, 0.0]])
    held = 0
    for _ in range(60):
        before = task.setpoint.clone()
        _, reward, terminated, truncated, extras = env.step(raw)
        assert not terminated.any() and not truncated.any()
        assert float(guard.clearance(task.setpoint.double())) >= 0.03 - 1e-6
        if extras["metrics"]["rejected"][0] == 1.0:
            held += 1
            torch.testing.assert_close(task.setpoint, before)
            distance = float(task.distance[0])
            torch.testing.assert_close(
                reward, torch.tensor([math.exp(-distance / 0.15) - 0.5]), atol=1e-5, rtol=0
            )
    assert held >= 10, "the shield never stopped the arm"
    assert float(task.setpoint[0, 1]) > float(SETPOINT_LOW[1]) + 0.05  # stopped well before the limit
    # The same drive without the shield goes on down to the setpoint limit.
    env, task, _ = make_env(num_envs=1, max_steps=500, terminate_at_limits=False)
    for _ in range(60):
        env.step(raw)
    assert float(guard.clearance(task.setpoint.double())) < 0.03


def test_reward_success_bonus_and_termination() -> None:
    env, task, _ = make_env(alpha=1.0)  # q reaches the setpoint in one step
    target = arm_kinematics().tool_position(task.setpoint.clone())
    offsets = torch.tensor([[0.03, 0.0, 0.0], [0.0, 0.5, 0.0], [0.0, 0.0, 0.049], [0.2, 0.0, 0.0]])
    task.goal.copy_(target + offsets)
    _, reward, terminated, truncated, extras = env.step(torch.zeros(NUM_ENVS, 4))
    d = offsets.norm(dim=1)
    success = d < 0.05
    expected = torch.exp(-d / 0.15) + 150.0 * success.float()
    torch.testing.assert_close(reward, expected, atol=1e-4, rtol=0)
    torch.testing.assert_close(extras["metrics"]["distance"], d, atol=1e-5, rtol=0)
    assert terminated.tolist() == success.tolist() == [True, False, True, False]
    assert not truncated.any()
    # A smaller bonus radius: the bonus and the termination need the tool closer.
    env, task, _ = make_env(alpha=1.0, bonus_radius=0.04)
    task.goal.copy_(arm_kinematics().tool_position(task.setpoint.clone()) + offsets)
    _, reward, terminated, *_ = env.step(torch.zeros(NUM_ENVS, 4))
    assert terminated.tolist() == [True, False, False, False]
    torch.testing.assert_close(reward, torch.exp(-d / 0.15) + 150.0 * (d < 0.04).float(), atol=1e-4, rtol=0)
    # The action-rate penalty on the change of the tanh action.
    env, task, _ = make_env(alpha=1.0)
    raw = torch.full((NUM_ENVS, 4), math.atanh(0.5))
    _, reward, *_ = env.step(raw)
    torch.testing.assert_close(reward, torch.exp(-task.distance / 0.15) - 0.02 * 4 * 0.25, atol=1e-5, rtol=0)
    _, reward, *_ = env.step(raw)  # the same action again: no rate penalty
    torch.testing.assert_close(reward, torch.exp(-task.distance / 0.15), atol=1e-5, rtol=0)
    # The progress term: w_p times the decrease of the distance over the step.
    env, task, provider = make_env(alpha=1.0, progress_weight=10.0)
    task.goal.copy_(arm_kinematics().tool_position(task.setpoint.clone()) + torch.tensor([0.3, 0.0, 0.0]))
    before = (task.goal - provider.derived["ee"].float()).norm(dim=1)
    task.distance.copy_(before)
    _, reward, *_ = env.step(torch.zeros(NUM_ENVS, 4))
    expected = math.exp(-0.3 / 0.15) + 10.0 * (before - 0.3)
    torch.testing.assert_close(reward, expected, atol=1e-4, rtol=0)


def test_truncates_at_max_steps() -> None:
    env, _, _ = make_env(max_steps=3)
    flags = [bool(env.step(torch.zeros(NUM_ENVS, 4))[3].all()) for _ in range(3)]
    assert flags == [False, False, True]


def test_terminates_on_non_finite_state_limits_and_predicted_collisions() -> None:
    env, task, provider = make_env(with_shield=True, max_steps=50)
    provider.q_bias[1, 2] = math.nan
    provider.q_bias[2, 3] = float(UPPER[3]) + 1.0  # the wrist beyond its limit
    _, reward, terminated, *_ = env.step(torch.zeros(NUM_ENVS, 4))
    assert terminated.tolist() == [False, True, True, False]
    assert torch.isfinite(reward).all() and torch.isfinite(env.obs).all()
    env, task, provider = make_env(with_shield=True, terminate_at_limits=False)
    provider.q_bias[2, 3] = float(UPPER[3]) + 1.0
    assert not env.step(torch.zeros(NUM_ENVS, 4))[2][2]
    # A state in collision (the forearm down in the hull) ends the episode when asked to.
    env, task, provider = make_env(with_shield=True, alpha=1.0, terminate_on_collision=True)
    onto = torch.tensor(ONTO_THE_HULL, dtype=torch.float64)
    provider.q_bias[0] = onto - task.setpoint[0].double()
    assert env.step(torch.zeros(NUM_ENVS, 4))[2].tolist() == [True, False, False, False]


def test_evaluation_goals_are_a_function_of_seed_and_env_index() -> None:
    first = make_env(num_envs=6, with_shield=True, evaluation=True, seed=3)
    again = make_env(num_envs=3, with_shield=True, evaluation=True, seed=3)
    other = make_env(num_envs=6, with_shield=True, evaluation=True, seed=4)
    env, task, _ = first
    assert task.segment.tolist() == [i % len(SEGMENTS) for i in range(6)]
    torch.testing.assert_close(again[1].goal, task.goal[:3])
    assert not torch.allclose(other[1].goal, task.goal)
    goals = task.goal.clone()
    for _ in range(3):
        env.step(torch.randn(6, 4))
    env.reset_all()
    torch.testing.assert_close(task.goal, goals)
    assert task.segment.tolist() == [i % len(SEGMENTS) for i in range(6)]


def test_training_goals_are_seeded_and_redrawn_at_resets() -> None:
    goals = [make_env(num_envs=8, seed=5)[1].goal.clone() for _ in range(2)]
    torch.testing.assert_close(goals[0], goals[1])
    env, task, _ = make_env(num_envs=8, seed=5)
    env.reset_all()
    assert not torch.allclose(task.goal, goals[0])


def test_goals_are_reachable_far_enough_and_screened_by_the_shield() -> None:
    guard = shield()
    _, task, _ = make_env(num_envs=512, with_shield=True, seed=1)
    start = task.start_position[task.segment]
    assert ((task.goal - start).norm(dim=1) >= 0.15).all()
    torch.testing.assert_close(arm_kinematics().tool_position(task.goal_q), task.goal)
    assert (guard.clearance(task.goal_q) > 0.05).all()
    low, high = torch.tensor(LOWER) + 0.25, torch.tensor(UPPER) - 0.25
    assert ((task.goal_q >= low.float()) & (task.goal_q <= high.float())).all()
    # Unscreened, a good part of the joint box is unsafe: the screen matters.
    _, plain, _ = make_env(num_envs=512, seed=1)
    assert (guard.clearance(plain.goal_q) <= 0.05).float().mean() > 0.1


def test_episode_summaries_count_successes_contacts_and_limits() -> None:
    task = make_task()
    trace = {
        "distance": np.array([0.5, 0.3, 0.04, 0.03]),
        "rejected": np.array([0.0, 1.0, 0.0, 1.0]),
        "limit": np.zeros(4),
        "contacts": np.array([0.0, 0.0, 2.0, 0.0]),
        **{f"ee_{a}": np.arange(4.0) + k for k, a in enumerate("xyz")},
        **{f"goal_{a}": np.full(4, 1.0 + k) for k, a in enumerate("xyz")},
    }
    s = task.summarize_episode(0, trace, "terminated")
    assert s["success"] and s["steps"] == 3 and s["contact_steps"] == 1 and s["rejections"] == 2
    assert s["final_distance"] == pytest.approx(0.03) and s["closest_distance"] == pytest.approx(0.03)
    assert s["time_to_success_s"] == pytest.approx(2 * DT) and s["limit_violations"] == 0
    assert s["goal"] == [1.0, 2.0, 3.0] and np.array(s["path"]).shape == (4, 3)
    # Closest before the end: the closest and the final distance differ.
    far = {**trace, "distance": np.array([0.5, 0.08, 0.2, 0.1]), "contacts": np.zeros(4)}
    s = task.summarize_episode(0, far, "ended: contact: elbow_box-hull")
    assert not s["success"] and s["time_to_success_s"] is None and s["contact_steps"] == 1
    assert s["closest_distance"] == pytest.approx(0.08) and s["final_distance"] == pytest.approx(0.1)
    no_signal = {k: v for k, v in far.items() if k != "contacts"}
    s = task.summarize_episode(0, {**no_signal, "limit": np.array([0.0, 1.0, 1.0, 0.0])}, "completed")
    assert s["contact_steps"] == 0 and s["limit_violations"] == 2
    assert task.summarize_episode(0, no_signal, "ended: joint limit: wrist_pitch")["limit_violations"] == 1


def test_battery_summary_and_figure(tmp_path: Path) -> None:
    env, task, provider = make_env(
        num_envs=3, with_shield=True, auto_reset=False, evaluation=True, max_steps=5
    )
    provider.contacts = torch.tensor([0.0, 1.0, 0.0])
    episodes = run_battery(env, lambda obs: torch.zeros(obs.shape[0], 4), list(SEGMENTS))
    assert [e["steps"] for e in episodes] == [5, 5, 5]
    assert [e["contact_steps"] for e in episodes] == [0, 5, 0]
    summary = task.summarize_battery("goals", episodes)
    row = summary["reach"]
    assert row["goals"] == 3 and row["successes"] == 0 and row["success_rate"] == 0.0
    assert (
        row["contacts"] == 5 and row["limit_violations"] == 0 and math.isnan(row["median_time_to_success_s"])
    )
    assert row["median_final_distance"] == pytest.approx(
        float(np.median([e["final_distance"] for e in episodes]))
    )
    paths = ArmReach.figures("goals", episodes, summary, tmp_path)
    assert paths and all(p.is_file() and p.stat().st_size > 0 for p in paths)


def test_batteries_measure_the_specs_rejection_rule_and_the_other() -> None:
    """`goals` under the spec's shield; a second battery swaps the fallback: hold <-> project."""
    task = make_task()
    assert task.batteries() == (Battery("goals"),)  # no shield: one rule, one battery
    for own, other in (("project", "hold"), ("slide", "hold"), ("hold", "project")):
        task.attach_shield(FkBoxClearance(FkBoxClearanceParams.model_validate(shield_params(fallback=own))))
        goals, second = task.batteries()
        assert goals == Battery("goals")  # the spec's own shield and params
        assert second == Battery(f"goals_{other}", shield_overrides={"fallback": other})


def test_misuse_is_reported() -> None:
    with pytest.raises(UsageError, match="no state channel 'elbow'"):
        make_task(q=["shoulder_yaw", "shoulder_pitch", "elbow", "wrist_pitch"])
    with pytest.raises(UsageError, match="every action channel"):
        make_task(setpoint=["shoulder_yaw_cmd"] * 4)
    with pytest.raises(ValueError, match="one entry per joint"):
        ArmReachParams.model_validate(task_params(max_delta=[0.05]))
    with pytest.raises(ValueError, match="leaves no room"):
        ArmReachParams.model_validate(task_params(goal_margin=2.0))
    with pytest.raises(UsageError, match="history"):
        short = Segment("reach", 0, 1, SEGMENTS[0].z, SEGMENTS[0].a, SEGMENTS[0].derived, None, "x")
        ArmReach(ArmReachParams.model_validate(task_params()), LAYOUT, [short], 2, DT, torch.device("cpu"))


def test_on_the_reach_simulator() -> None:
    """A few steps in `mujoco.tracked`'s reach mode through `BackendProvider`, under the spec's shield."""
    spec = load_spec(ROOT / "specs" / "arm.yaml", "smoke")
    backend = build_backend(spec)
    catalog = backend.catalog()
    projection = Projection(
        tuple(c.name for c in spec.state), tuple(c.signal for c in spec.state), (False,) * len(spec.state),
        tuple(c.name for c in spec.action), tuple(c.signal for c in spec.action),
        tuple(float(catalog[c.signal].bounds[0]) for c in spec.action),  # type: ignore[index]
        tuple(float(catalog[c.signal].bounds[1]) for c in spec.action),  # type: ignore[index]
        {"reach": ()},
    )  # fmt: skip
    derived = derived_plugins(spec, projection)
    history = history_length(spec, 8)
    segments = record_references(spec, backend, projection, derived, "reach", 2, reference_length(spec),
                                 history, seed=7)  # fmt: skip
    provider = BackendProvider(spec, backend, projection, derived, tuple(spec.regimes), 2)
    task = build_task(spec, provider.layout, segments, 2, {"evaluation": True, "seed": 12345})
    env = TaskEnv(task, provider, build_shield(spec), auto_reset=False)
    assert task.shield is not None and env.shield is None  # the task applies the shield itself
    for e, s in enumerate(segments):
        torch.testing.assert_close(provider.z[e], s.z[history - 1])
    episodes = run_battery(env, lambda obs: torch.ones(obs.shape[0], 4), segments)
    provider.close()
    for episode in episodes:
        assert episode["status"] == "completed" and episode["steps"] == 20 and episode["contact_steps"] == 0
        assert episode["limit_violations"] == 0 and np.isfinite(episode["final_distance"])
    # The tool by FK of the simulator's joint angles is the simulator's own tool site.
    tool = torch.stack([provider.signal(f"arm.tool.{a}") for a in "xyz"], dim=1)
    torch.testing.assert_close(provider.derived["ee"], tool, atol=1e-6, rtol=0)
