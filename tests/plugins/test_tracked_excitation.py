"""The `tracked_maneuvers` and `arm_targets` excitations: contract, determinism, bounds, rate limits."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from pydantic import ValidationError

from abstractor import registry as reg
from abstractor.contracts.backend import Signal, SignalCatalog
from abstractor.contracts.excitation import Excitation, Maneuver
from abstractor.errors import UsageError
from abstractor.testing import ExcitationContract
from plugins.tracked import arm
from plugins.tracked.arm_targets import ArmTargetsParams
from plugins.tracked.backend import CATALOG, COMMANDS, StepInfo, TrackedBackend, TrackedParams, TrackedRegime
from plugins.tracked.maneuvers import FAMILY_NAMES, TrackedManeuversParams

DT = 0.02
DRIVER = ("driver.steering", "driver.throttle", "driver.braking")
Q_CMD = tuple(f"arm.q_cmd.{joint}" for joint in arm.JOINTS)


class TestTrackedManeuversContract(ExcitationContract):
    plugin_name = "tracked_maneuvers"
    commands = COMMANDS


class TestArmTargetsContract(ExcitationContract):
    plugin_name = "arm_targets"
    commands = COMMANDS


def excitation(name: str, **params: Any) -> Excitation:
    info = reg.excitations.get(name)
    plugin = info.obj(info.params.model_validate(params))
    assert isinstance(plugin, Excitation)
    return plugin


def draws(
    name: str, n: int, sample_dt: float = DT, catalog: SignalCatalog = COMMANDS, **params: Any
) -> list[Maneuver]:
    plugin = excitation(name, **params)
    return [plugin.episode(np.random.default_rng(seed), catalog, sample_dt) for seed in range(n)]


def cols(maneuver: Maneuver, names: tuple[str, ...], catalog: SignalCatalog = COMMANDS) -> np.ndarray:
    return maneuver.commands[:, catalog.indices(names)]


def in_bounds(maneuver: Maneuver, catalog: SignalCatalog = COMMANDS) -> bool:
    low = np.array([s.bounds[0] for s in catalog if s.bounds is not None])
    high = np.array([s.bounds[1] for s in catalog if s.bounds is not None])
    return bool(((maneuver.commands >= low - 1e-12) & (maneuver.commands <= high + 1e-12)).all())


# tracked_maneuvers


@pytest.fixture(scope="module")
def maneuvers() -> list[Maneuver]:
    return draws("tracked_maneuvers", 200)


def test_maneuvers_are_seeded_and_differ_between_seeds() -> None:
    plugin = excitation("tracked_maneuvers")
    a = plugin.episode(np.random.default_rng(4), COMMANDS, DT)
    b = plugin.episode(np.random.default_rng(4), COMMANDS, DT)
    c = plugin.episode(np.random.default_rng(5), COMMANDS, DT)
    np.testing.assert_array_equal(a.commands, b.commands)
    assert a.family == b.family
    assert a.commands.shape != c.commands.shape or not np.array_equal(a.commands, c.commands)


def test_all_eleven_families_are_drawn_about_equally(maneuvers: list[Maneuver]) -> None:
    assert len(FAMILY_NAMES) == 11
    counts = {name: sum(m.family == name for m in maneuvers) for name in FAMILY_NAMES}
    assert min(counts.values()) >= 8, counts  # 18 expected each


def test_maneuvers_are_in_bounds_with_home_arm_targets_and_drawn_durations(maneuvers: list[Maneuver]) -> None:
    durations = []
    for m in maneuvers:
        assert in_bounds(m) and np.isfinite(m.commands).all()
        np.testing.assert_array_equal(cols(m, Q_CMD), np.tile(arm.HOME, (len(m.commands), 1)))
        durations.append(len(m.commands) * DT)
    assert min(durations) >= 12.0 - 1e-9 and max(durations) <= 16.0 + 1e-9
    assert max(durations) - min(durations) > 3.0


def test_maneuvers_are_rate_limited_and_press_both_pedals_only_in_pedal_mix(
    maneuvers: list[Maneuver],
) -> None:
    both = []
    for m in maneuvers:
        steering, throttle, braking = cols(m, DRIVER).T
        steps = np.abs(np.diff(np.concatenate([[0.0], steering])))
        assert steps.max() <= 2.0 * DT + 1e-12, m.family
        for pedal in (throttle, braking):
            assert np.abs(np.diff(np.concatenate([[0.0], pedal]))).max() <= 2.0 * DT + 1e-12, m.family
        pressed = (throttle > 0.05) & (braking > 0.05)
        if m.family == "pedal_mix":
            both.append(pressed.mean())
        else:
            assert not ((throttle > 0) & (braking > 0)).any(), m.family
            pedal = throttle - braking
            assert np.abs(np.diff(np.concatenate([[0.0], pedal]))).max() <= 2.0 * DT + 1e-12, m.family
    # pedal_mix presses both most of the time, over the whole range of each.
    assert len(both) >= 8 and float(np.mean(both)) > 0.4, both
    mixed = np.concatenate([cols(m, DRIVER) for m in maneuvers if m.family == "pedal_mix"])
    assert mixed[:, 1].max() > 0.9 and mixed[:, 2].max() > 0.9 and np.abs(mixed[:, 0]).max() > 0.9


def test_maneuvers_excite_the_whole_command_range(maneuvers: list[Maneuver]) -> None:
    everything = np.concatenate([cols(m, DRIVER) for m in maneuvers])
    assert everything[:, 0].min() < -0.9 and everything[:, 0].max() > 0.9
    assert everything[:, 1].max() > 0.9 and everything[:, 2].max() > 0.9
    for family in ("pivot", "steer_while_braking", "launch_brake", "stop_and_go"):
        braked = np.array([cols(m, DRIVER)[:, 2].max() for m in maneuvers if m.family == family])
        # stop_and_go releases the pedal instead of braking one stop in three, so some episodes never brake.
        assert (braked > 0.1).mean() >= (0.7 if family == "stop_and_go" else 1.0), family
    coasting = [m for m in maneuvers if m.family == "coast_down"]
    assert all((cols(m, DRIVER)[-50:, 1:] == 0).all() for m in coasting)  # ends coasting, no pedal
    pivots = [np.abs(cols(m, DRIVER)[:, 0]).max() for m in maneuvers if m.family == "pivot"]
    assert min(pivots) >= 0.8 - 1e-12


@pytest.mark.parametrize("rate", [1.0, 0.3])
def test_steering_rate_param_bounds_the_slew(rate: float) -> None:
    for m in draws("tracked_maneuvers", 40, steering_rate=rate):
        steering = np.concatenate([[0.0], cols(m, DRIVER)[:, 0]])
        assert np.abs(np.diff(steering)).max() <= rate * DT + 1e-12


def test_scales_and_family_weights_are_applied() -> None:
    scaled = draws("tracked_maneuvers", 60, throttle_scale=0.5, steering_scale=0.4)
    assert max(cols(m, DRIVER)[:, 1].max() for m in scaled) <= 0.5 + 1e-12
    assert max(np.abs(cols(m, DRIVER)[:, 0]).max() for m in scaled) <= 0.4 + 1e-12
    only = draws("tracked_maneuvers", 20, family_weights={"chirp": 1.0, "pivot": 0.0})
    assert {m.family for m in only} == {"chirp"}
    assert excitation("tracked_maneuvers", family_weights={"chirp": 1.0, "pivot": 0.0}).families() == (
        "chirp",
    )


def test_maneuver_columns_follow_the_catalog_order() -> None:
    shuffled = SignalCatalog(tuple(COMMANDS.signals[i] for i in (5, 2, 0, 6, 1, 3, 4)))
    extra = SignalCatalog(
        (*shuffled.signals, Signal("aux", "1", "an extra command", "command", bounds=(0.5, 1.0)))
    )
    reference = excitation("tracked_maneuvers").episode(np.random.default_rng(9), COMMANDS, DT)
    moved = excitation("tracked_maneuvers").episode(np.random.default_rng(9), extra, DT)
    for name in COMMANDS.names:
        np.testing.assert_array_equal(
            moved.commands[:, extra.index(name)], reference.commands[:, COMMANDS.index(name)]
        )
    np.testing.assert_array_equal(moved.commands[:, extra.index("aux")], 0.5)  # held at 0, clipped


def test_maneuvers_work_without_arm_signals_and_need_the_driver_ones() -> None:
    driver_only = SignalCatalog(tuple(s for s in COMMANDS if s.name in DRIVER))
    m = excitation("tracked_maneuvers").episode(np.random.default_rng(0), driver_only, DT)
    assert m.commands.shape[1] == 3
    with pytest.raises(UsageError, match=r"driver\.throttle"):
        no_throttle = SignalCatalog(tuple(s for s in COMMANDS if s.name != "driver.throttle"))
        excitation("tracked_maneuvers").episode(np.random.default_rng(0), no_throttle, DT)


@pytest.mark.parametrize(
    "params",
    [
        {"family_weights": {"zigzag": 1.0}},
        {"family_weights": {"chirp": -1.0, "pivot": 1.0}},
        {"family_weights": {"chirp": 0.0}},
        {"duration_min_s": 16.0, "duration_max_s": 12.0},
        {"throttle_scale": 1.5},
        {"steering_rate": 0.0},
        {"unknown_key": 1},
    ],
)
def test_bad_maneuver_params_are_rejected(params: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        TrackedManeuversParams.model_validate(params)


# arm_targets


@pytest.fixture(scope="module")
def targets() -> list[Maneuver]:
    return draws("arm_targets", 100)


def test_targets_are_seeded() -> None:
    a, b = draws("arm_targets", 2), draws("arm_targets", 2)
    np.testing.assert_array_equal(a[1].commands, b[1].commands)
    assert not np.array_equal(a[0].commands, a[1].commands)


def test_targets_start_at_home_and_are_rate_limited(targets: list[Maneuver]) -> None:
    max_step = np.array([0.05, 0.04, 0.04, 0.04])
    for m in targets:
        assert m.family == "targets" and m.commands.shape == (round(4.0 / DT), len(COMMANDS))
        q = cols(m, Q_CMD)
        np.testing.assert_array_equal(q[0], arm.HOME)
        assert (np.abs(np.diff(q, axis=0)) <= max_step + 1e-12).all()
        np.testing.assert_array_equal(cols(m, DRIVER), np.tile([0.0, 0.0, 1.0], (len(q), 1)))


def test_targets_stay_inside_the_shrunk_limits_and_cover_them(targets: list[Maneuver]) -> None:
    q = np.concatenate([cols(m, Q_CMD) for m in targets])
    margin = ArmTargetsParams().margin
    assert margin == 0.15
    assert (q >= arm.LOWER + margin - 1e-12).all() and (q <= arm.UPPER - margin + 1e-12).all()
    span = (q.max(axis=0) - q.min(axis=0)) / (arm.UPPER - arm.LOWER - 2 * margin)
    assert (span > 0.8).all(), span


def test_a_new_goal_is_drawn_about_every_retarget_s() -> None:
    # With steps large enough to reach every goal at once, q_cmd is piecewise constant.
    (m,) = draws("arm_targets", 1, max_step=(10.0, 10.0, 10.0, 10.0), duration_s=30.0, retarget_s=1.5)
    q = cols(m, Q_CMD)
    changes = np.flatnonzero(np.abs(np.diff(q, axis=0)).max(axis=1) > 0) + 1
    intervals = np.diff(changes) * DT
    assert len(changes) >= 15
    assert intervals.min() >= 0.75 * 1.5 - DT - 1e-9 and intervals.max() <= 1.25 * 1.5 + DT + 1e-9
    assert intervals.std() > 0.05  # jittered


def test_targets_need_the_arm_signals_and_room_inside_the_limits() -> None:
    driver_only = SignalCatalog(tuple(s for s in COMMANDS if s.name in DRIVER))
    with pytest.raises(UsageError, match=r"arm\.q_cmd\.shoulder_yaw"):
        excitation("arm_targets").episode(np.random.default_rng(0), driver_only, DT)
    with pytest.raises(UsageError, match="margin"):
        excitation("arm_targets", margin=1.5).episode(np.random.default_rng(0), COMMANDS, DT)
    arm_only = SignalCatalog(tuple(s for s in COMMANDS if s.name in Q_CMD))
    m = excitation("arm_targets").episode(np.random.default_rng(0), arm_only, DT)
    assert m.commands.shape[1] == 4 and in_bounds(m, arm_only)


@pytest.mark.parametrize(
    "params",
    [
        {"max_step": (0.05, 0.04)},
        {"max_step": (0.05, 0.04, 0.0, 0.04)},
        {"home": (0.0,)},
        {"retarget_jitter": 1.0},
        {"duration_s": 0.0},
        {"margin": -0.1},
        {"unknown_key": 1},
    ],
)
def test_bad_target_params_are_rejected(params: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        ArmTargetsParams.model_validate(params)


def episode_end(info: StepInfo) -> str:
    """What ended a reach episode: "hull", "ground", "tread" or "self" contact, "joint limit", "unstable"."""
    if info.unstable:
        return "unstable"
    if info.reason.startswith("contact: "):
        geoms = info.reason.removeprefix("contact: ")
        return next((kind for kind in ("ground", "hull", "tread") if kind in geoms), "self")
    return info.reason.split(":")[0]


def test_target_episodes_end_at_contacts_not_at_joint_limits() -> None:
    """In the reach backend the PD's overshoot and sag stay inside the margin: no joint-limit ends."""
    sim = TrackedBackend(TrackedParams(settle_s=0.5)).make(TrackedRegime(mode="reach"), 0, DT)
    q_index = CATALOG.indices(tuple(f"arm.q.{joint}" for joint in arm.JOINTS))
    margin = ArmTargetsParams().margin
    ends: dict[str, int] = {}
    furthest = 0.0  # how far the joints go past the goal range (rad)
    for m in draws("arm_targets", 30):
        sim.reset()
        end = "full length"
        for row in m.commands:
            info = sim.step(row)
            q = sim.read()[q_index]
            furthest = max(
                furthest, float(np.max(np.maximum(q - arm.UPPER + margin, arm.LOWER + margin - q)))
            )
            if info.terminated or info.unstable:
                end = episode_end(info)
                break
        ends[end] = ends.get(end, 0) + 1
    print(f"arm_targets in reach mode, 30 episodes: {ends}; furthest past the goal range {furthest:.3f} rad")
    assert "joint limit" not in ends and "unstable" not in ends, ends
    assert furthest < margin / 2
