"""Loading specs: extends, profiles, overrides, normalisation, immutability, `spec show`."""

from __future__ import annotations

from pathlib import Path

import pydantic
import pytest
import yaml
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.spec import load_spec, validate_all_profiles
from abstractor.spec.source import Location, SourceTree, apply_override, format_path


def test_good_spec_loads_with_normalized_params(spec_dir: Path) -> None:
    spec = load_spec(spec_dir / "good" / "toy.yaml")
    assert spec.name == "toy"
    assert spec.backend.params == {"mass": 2.0}
    # Regime backend params are filled with the plugin's defaults.
    assert spec.regimes["smooth"].backend == {"damping": 0.5, "noise": 0.0}
    assert spec.collection is not None and spec.collection.excitation.params == {
        "duration_s": 2.0,
        "hold_s": 0.5,
    }
    assert spec.training_regimes == ("smooth", "rough")
    assert [c.name for c in spec.state] == ["x", "v", "yaw_rate"]


def test_spec_is_frozen(spec_dir: Path) -> None:
    spec = load_spec(spec_dir / "good" / "toy.yaml")
    with pytest.raises(pydantic.ValidationError):
        spec.name = "other"  # type: ignore[misc]


def test_extends_profile_and_overrides(spec_dir: Path) -> None:
    child = load_spec(spec_dir / "good" / "toy_child.yaml")
    assert (child.name, child.sample_dt, child.training.epochs) == ("toy_child", 0.01, 5)
    assert child.training.domain_mix == {"smooth": 0.75, "rough": 0.25}  # inherited
    smoke = load_spec(
        spec_dir / "good" / "toy_child.yaml", "smoke", ["training.lr=0.001", "state.0.name=pos"]
    )
    assert smoke.training.epochs == 1  # the profile overrides the child
    assert smoke.collection is not None and smoke.collection.episodes == {"smooth": 2, "rough": 1}
    assert smoke.training.lr == 0.001 and smoke.state[0].name == "pos"


def test_exponent_floats_without_a_dot_or_a_sign_are_numbers(spec_dir: Path, tmp_path: Path) -> None:
    # PyYAML (YAML 1.1) reads `1e-4` and `3.0e5` as text; a spec reads them as YAML 1.2 does.
    spec = load_spec(spec_dir / "good" / "toy.yaml", None, ["training.lr=1e-4", "training.lr_min=3.0e-6"])
    assert (spec.training.lr, spec.training.lr_min) == (1e-4, 3e-6)
    text = (spec_dir / "good" / "toy.yaml").read_text() + "\n"
    (tmp_path / "toy.yaml").write_text(text.replace("training:\n", "training:\n  lr: 2E-4\n", 1))
    assert load_spec(tmp_path / "toy.yaml").training.lr == 2e-4
    tree = SourceTree({"a": 1}, {}, "f.yaml")
    assert apply_override(tree, "a=1e5x").data == {"a": "1e5x"}  # not a number: text, as before


def test_validate_all_profiles(spec_dir: Path) -> None:
    resolved = validate_all_profiles(spec_dir / "good" / "toy.yaml")
    assert set(resolved) == {None, "smoke", "paper"}
    assert resolved["paper"].training.batches_per_epoch == 2000


def test_override_creates_nested_keys_and_replaces_lists() -> None:
    tree = SourceTree({"a": {"b": [1, 2]}}, {}, "f.yaml")
    out = apply_override(tree, "a.c.d=[3, 4]")
    assert out.data == {"a": {"b": [1, 2], "c": {"d": [3, 4]}}}
    assert out.locate(("a", "c", "d")) == Location("override '-o a.c.d=[3, 4]'")
    assert apply_override(tree, "a.b.1=true").data == {"a": {"b": [1, True]}}
    assert tree.data == {"a": {"b": [1, 2]}}  # the input is not mutated


def test_format_path() -> None:
    assert format_path(("state", 3, "signal")) == "state[3].signal"


def test_spec_show_prints_resolved_yaml(spec_dir: Path) -> None:
    result = CliRunner().invoke(
        app,
        ["spec", "show", str(spec_dir / "good" / "toy_child.yaml"), "-p", "smoke", "-o", "training.seed=9"],
    )
    assert result.exit_code == 0, result.output
    shown = yaml.safe_load(result.stdout)
    assert (
        shown["name"] == "toy_child" and shown["training"]["epochs"] == 1 and shown["training"]["seed"] == 9
    )
    assert "extends" not in shown
    assert shown["regimes"]["rough"]["backend"] == {"damping": 3.0, "noise": 0.1}


def test_spec_validate_ok(spec_dir: Path) -> None:
    result = CliRunner().invoke(app, ["spec", "validate", str(spec_dir / "good" / "toy.yaml")])
    assert result.exit_code == 0, result.output
    assert "ok" in result.stdout and "smoke, paper" in result.stdout
