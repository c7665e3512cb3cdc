"""The backend contract suite on every regime of every shipped spec (one generated suite per spec × regime).

Each suite builds the spec's backend with the spec's own params (the settling time shortened, as in
tests/test_builtin_plugins.py) and simulates the regime's backend params (terrain, soil, bumps, mode)
at the spec's sample_dt, under bounded random commands.
"""

from __future__ import annotations

from abstractor.spec import load_spec
from abstractor.testing import BackendContract
from tests.conftest import ROOT

SPECS = sorted((ROOT / "specs").glob("*.yaml"))
STEPS = 10
"""Steps of each rollout: enough to leave the settled start, few enough to keep every regime fast."""
LIGHTER = {"mujoco.vehicle": {"settle_s": 0.2}, "mujoco.tracked": {"settle_s": 0.2}}
"""Backend params set over the spec's: the soil model makes a settled second of the HMMWV cost ~5 s."""

GENERATED: list[str] = []
for _path in SPECS:
    _spec = load_spec(_path, None, [])
    for _regime, _section in _spec.regimes.items():
        _name = f"Test_{_path.stem}_{_regime}"
        globals()[_name] = type(
            _name,
            (BackendContract,),
            {
                "plugin_name": _spec.backend.plugin,
                "params": {**_spec.backend.params, **LIGHTER.get(_spec.backend.plugin, {})},
                "regime": dict(_section.backend),
                "sample_dt": _spec.sample_dt,
                "steps": STEPS,
            },
        )
        GENERATED.append(_name)


def test_every_regime_of_every_shipped_spec_has_a_suite() -> None:
    expected = {f"Test_{p.stem}_{r}" for p in SPECS for r in load_spec(p, None, []).regimes}
    assert set(GENERATED) == expected and len(SPECS) >= 3
    assert {"Test_hmmwv_soft", "Test_hmmwv_bumpy"} <= expected  # soil and bumps included
