"""The contract suites run on the toy plugins, and catch a broken backend and a broken shield."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from pydantic import BaseModel

from abstractor import registry as reg
from abstractor.contracts.backend import Simulation, StepInfo
from abstractor.testing import (
    BackendContract,
    DerivedContract,
    ExcitationContract,
    ShieldContract,
    contract_for,
)
from plugins.shields.fk_clearance import FkBoxClearance
from plugins.shields.fk_clearance_params import FkBoxClearanceParams
from plugins.tracked.arm import LOWER, UPPER
from plugins.tracked.kinematics import shield_params
from tests.fixtures.toy_plugins import CartBackend, CartParams, CartSim


class TestCartBackend(BackendContract):
    plugin_name = "toy.cart"
    regime = {"damping": 1.0, "noise": 0.2}


class TestStepExcitation(ExcitationContract):
    plugin_name = "toy.steps"


class TestHeadingDerived(DerivedContract):
    plugin_name = "toy.heading"
    params = {"gain": 2.0}


class _Unseeded(CartSim):
    """Ignores the seed: a contract violation."""

    def reset(self) -> None:
        super().reset()
        self.data.qvel[0] = np.random.default_rng().standard_normal()


class _UnseededBackend(CartBackend):
    """A cart whose initial state is not seeded (test fixture)."""

    def make(self, regime: BaseModel, seed: int, sample_dt: float) -> Simulation:
        assert isinstance(self.params, CartParams)
        return _Unseeded(self.params.mass, 0.5, 0.0, seed, sample_dt)


class _BrokenContract(BackendContract):
    plugin_name = "toy.unseeded"


def test_suite_catches_an_unseeded_backend() -> None:
    reg.backends.add("toy.unseeded", _UnseededBackend, params=CartParams)
    try:
        with pytest.raises(AssertionError):
            _BrokenContract().test_same_seed_same_data()
    finally:
        reg.backends.remove("toy.unseeded")


def test_step_info_defaults() -> None:
    assert StepInfo() == StepInfo(terminated=False, unstable=False, reason="")


def test_contract_for_every_kind() -> None:
    for kind in reg.KINDS:
        assert contract_for(kind).kind == kind


class _ReturnsRejected(FkBoxClearance):
    """Flags unsafe proposals but returns them anyway: a contract violation."""

    def filter(self, current: torch.Tensor, proposed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        _, rejected = super().filter(current, proposed)
        return proposed.clone(), rejected


class _BrokenShieldContract(ShieldContract):
    plugin_name = "toy.returns_rejected"
    params = shield_params()
    low, high = tuple(LOWER), tuple(UPPER)


def test_suite_catches_a_shield_that_returns_rejected_proposals() -> None:
    reg.shields.add("toy.returns_rejected", _ReturnsRejected, params=FkBoxClearanceParams)
    try:
        _BrokenShieldContract().test_filter_shapes_and_determinism()
        with pytest.raises(AssertionError, match="a rejected proposal was returned"):
            _BrokenShieldContract().test_never_returns_a_rejected_proposal()
    finally:
        reg.shields.remove("toy.returns_rejected")
