"""The `vehicle_maneuvers` excitation: contract, family weights, smoothness, regime overrides, params."""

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
from plugins.excitation.vehicle_maneuvers import FAMILY_WEIGHTS, VehicleManeuversParams

DRIVER = SignalCatalog(
    (
        Signal("driver.steering", "1", "normalized steering, left positive", "command", bounds=(-1.0, 1.0)),
        Signal("driver.throttle", "1", "normalized throttle", "command", bounds=(0.0, 1.0)),
        Signal("driver.braking", "1", "normalized braking", "command", bounds=(0.0, 1.0)),
    )
)
SOFT_SOIL = {"duration_min_s": 12.0, "duration_max_s": 18.0, "throttle_scale": 0.6, "steering_scale": 0.7}


class TestContract(ExcitationContract):
    plugin_name = "vehicle_maneuvers"
    commands = DRIVER


def excitation(**params: Any) -> Excitation:
    info = reg.excitations.get("vehicle_maneuvers")
    plugin = info.obj(info.params.model_validate(params))
    assert isinstance(plugin, Excitation)
    return plugin


def draws(n: int, sample_dt: float = 0.05, **params: Any) -> list[Maneuver]:
    plugin = excitation(**params)
    return [plugin.episode(np.random.default_rng(seed), DRIVER, sample_dt) for seed in range(n)]


def test_families_follow_their_weights() -> None:
    counts = {name: 0 for name in FAMILY_WEIGHTS}
    for maneuver in draws(400):
        counts[maneuver.family] += 1
    total = sum(FAMILY_WEIGHTS.values())
    for name, weight in FAMILY_WEIGHTS.items():
        assert abs(counts[name] / 400 - weight / total) < 0.07, counts


def test_only_weighted_families_are_drawn() -> None:
    plugin = excitation(family_weights={"chirp": 1.0, "doublet": 0.0})
    assert plugin.families() == ("chirp",)
    assert {m.family for m in draws(20, family_weights={"chirp": 1.0, "doublet": 0.0})} == {"chirp"}


@pytest.mark.parametrize("rate", [1.0, 0.4])
def test_steering_slew_rate_is_bounded(rate: float) -> None:
    sample_dt = 0.02
    for maneuver in draws(60, sample_dt, steering_rate=rate):
        steering = np.concatenate([[0.0], maneuver.commands[:, 0]])
        assert np.abs(np.diff(steering)).max() <= rate * sample_dt + 1e-12, maneuver.family


def test_throttle_and_braking_are_pressed_together_only_in_pedal_mix() -> None:
    braked, mixed = 0, []
    for maneuver in draws(200):
        throttle, braking = maneuver.commands[:, 1], maneuver.commands[:, 2]
        both = (throttle > 0.1) & (braking > 0.1)
        if maneuver.family == "pedal_mix":
            mixed.append(both.mean())
        else:
            assert not both.any(), maneuver.family
        braked += int(braking.max() > 0.1)
    assert braked > 50, "braking phases should be common"
    # Two segments in three carry a braking level on top of the throttle.
    assert len(mixed) > 5 and np.mean(mixed) > 0.2, mixed


def test_the_spec_keeps_a_profile_without_pedal_mix() -> None:
    from abstractor.spec import load_spec
    from tests.conftest import ROOT

    spec = load_spec(ROOT / "specs" / "hmmwv.yaml", "no_pedal_mix")
    assert spec.collection is not None
    weights = spec.collection.excitation.params["family_weights"]
    assert "pedal_mix" not in weights and set(weights) == set(FAMILY_WEIGHTS) - {"pedal_mix"}


def test_episodes_start_from_rest() -> None:
    for maneuver in draws(30):
        assert np.abs(maneuver.commands[0]).max() < 0.1


def test_soft_soil_override_shortens_episodes_and_lowers_peaks() -> None:
    sample_dt = 0.05
    default, soft = draws(100, sample_dt), draws(100, sample_dt, **SOFT_SOIL)
    assert {m.commands.shape[0] for m in default} == {round(20.0 / sample_dt)}
    durations = np.array([m.commands.shape[0] * sample_dt for m in soft])
    assert durations.min() >= 12.0 - 1e-9 and durations.max() <= 18.0 + 1e-9
    assert durations.max() - durations.min() > 3.0
    assert max(m.commands[:, 1].max() for m in soft) <= 0.6 + 1e-12
    assert max(np.abs(m.commands[:, 0]).max() for m in soft) <= 0.7 + 1e-12
    for column in (0, 1):
        peaks = [np.mean([np.abs(m.commands[:, column]).max() for m in ms]) for ms in (default, soft)]
        assert peaks[1] < 0.8 * peaks[0]


def test_columns_follow_the_catalog_order_and_names_come_from_params() -> None:
    renamed = SignalCatalog(
        (
            Signal("aux", "1", "an extra command", "command", bounds=(0.5, 1.0)),
            Signal("brake", "1", "braking", "command", bounds=(0.0, 1.0)),
            Signal("gas", "1", "throttle", "command", bounds=(0.0, 1.0)),
            Signal("wheel", "1", "steering", "command", bounds=(-1.0, 1.0)),
        )
    )
    plugin = excitation(steering="wheel", throttle="gas", braking="brake")
    reference = excitation().episode(np.random.default_rng(5), DRIVER, 0.05)
    moved = plugin.episode(np.random.default_rng(5), renamed, 0.05)
    np.testing.assert_array_equal(moved.commands[:, [3, 2, 1]], reference.commands)
    np.testing.assert_array_equal(moved.commands[:, 0], 0.5)


def test_missing_signal_is_a_usage_error() -> None:
    catalog = SignalCatalog((Signal("cmd.a", "1", "a", "command", bounds=(-1.0, 1.0)),))
    with pytest.raises(UsageError, match=r"driver\.steering"):
        excitation().episode(np.random.default_rng(0), catalog, 0.01)


@pytest.mark.parametrize(
    "params",
    [
        {"family_weights": {"zigzag": 1.0}},
        {"family_weights": {"chirp": -0.1, "doublet": 1.0}},
        {"family_weights": {"chirp": 0.0}},
        {"band_weights": {"ludicrous": 1.0}},
        {"duration_min_s": 18.0, "duration_max_s": 12.0},
        {"duration_min_s": 0.0},
        {"throttle_scale": 1.5},
        {"steering_rate": 0.0},
        {"unknown_key": 1},
    ],
)
def test_bad_params_are_rejected(params: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        VehicleManeuversParams.model_validate(params)
