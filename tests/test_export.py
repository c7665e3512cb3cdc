"""`abstractor export` and `--check`: ONNX graphs that agree with torch, a manifest that is the contract."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import onnxruntime as ort
import pytest
import torch
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.dynamics.ensemble import Ensemble
from abstractor.dynamics.projection import Normalization, Projection
from abstractor.export_check import apply_processing, check
from abstractor.export_graphs import PhysicalNRD
from abstractor.runs import spec_hash
from abstractor.spec import load_spec
from plugins.models.transformer import CausalTransformer, CausalTransformerParams
from tests.conftest import ROOT

SPEC = ROOT / "specs" / "hmmwv.yaml"


def export_and_check(spec: Path, runs: Path, out: Path) -> str:
    """`abstractor export SPEC -p smoke --out OUT` (which checks what it wrote); its output."""
    result = CliRunner().invoke(
        app, ["export", str(spec), "-p", "smoke", "--runs-dir", str(runs), "--out", str(out)]
    )
    assert result.exit_code == 0, result.output
    assert {p.name for p in out.iterdir()} >= {"policy.onnx", "nrd_step.onnx", "manifest.json", "golden.npz"}
    return result.stdout


@pytest.fixture(scope="module")
def exported(hmmwv_smoke_run: tuple[Path, str], tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("hmmwv-export") / "export"
    export_and_check(SPEC, hmmwv_smoke_run[0], out)
    return out


def test_export_check_passes_and_covers_every_graph(
    exported: Path, hmmwv_smoke_run: tuple[Path, str]
) -> None:
    rows = check(exported, hmmwv_smoke_run[0])
    assert all(row.passed for row in rows), [(r.name, r.error, r.note) for r in rows if not r.passed]
    names = " | ".join(row.name for row in rows)
    for part in ("policy: onnxruntime vs torch", "nrd_step: onnxruntime vs torch",
                 "nrd_stream: onnxruntime vs the env's torch streamer over 200 steps",
                 "action_processing vs the task's commands", "manifest fields vs the spec"):  # fmt: skip
        assert part in names
    manifest = json.loads((exported / "manifest.json").read_text())
    layout = manifest["policy"]["inputs"]["obs"]["layout"]
    assert sum(part["width"] for part in layout) == manifest["policy"]["inputs"]["obs"]["shape"][1]
    assert [c["name"] for c in manifest["action"]] == ["steering", "throttle", "braking"]
    spec = load_spec(SPEC, "smoke")
    assert manifest["dt"] == spec.sample_dt and manifest["spec"]["hash"] == spec_hash(spec)
    assert manifest["policy_dt"] == pytest.approx(
        spec.sample_dt * manifest["policy"]["action_processing"]["repeat"]
    )
    assert {"torch", "mujoco", "rsl-rl-lib", "abstractor"} <= set(manifest["versions"])
    assert all(c["unit"] != "?" for c in manifest["state"])


def test_an_edited_action_scale_fails_the_check_naming_the_field(
    exported: Path, hmmwv_smoke_run: tuple[Path, str], tmp_path: Path
) -> None:
    edited = tmp_path / "edited"
    shutil.copytree(exported, edited)
    path = edited / "manifest.json"
    manifest = json.loads(path.read_text())
    manifest["policy"]["action_processing"]["scale"][0] *= 1.5
    path.write_text(json.dumps(manifest))
    result = CliRunner().invoke(
        app, ["export", "--check", str(edited), "--runs-dir", str(hmmwv_smoke_run[0])]
    )
    assert result.exit_code != 0
    assert "manifest field policy.action_processing.scale" in result.output.replace("\n", " ")
    # Without the spec to re-derive it from, the golden commands still catch it, per channel.
    manifest["spec"]["file"] = str(tmp_path / "gone.yaml")
    path.write_text(json.dumps(manifest))
    failed = [row for row in check(edited, hmmwv_smoke_run[0]) if not row.passed]
    assert [row.name for row in failed] == ["action_processing vs the task's commands"]
    assert "steering" in failed[0].note


def test_a_changed_graph_fails_the_check(
    exported: Path, hmmwv_smoke_run: tuple[Path, str], tmp_path: Path
) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(exported, broken)
    golden = dict(np.load(broken / "golden.npz"))
    golden["stream.z_next"] = golden["stream.z_next"] + 1e-3 * golden["stream.z_next"].std()
    np.savez(broken / "golden.npz", **golden)
    failed = [row.name for row in check(broken, hmmwv_smoke_run[0]) if not row.passed]
    assert failed == ["nrd_stream (onnxruntime) vs golden over 200 steps, in state stds"]


def test_check_refuses_a_folder_that_is_no_export(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["export", "--check", str(tmp_path)])
    assert result.exit_code != 0 and "holds no readable manifest.json" in result.output


def random_model(window: int = 3, layers: int = 2) -> CausalTransformer:
    torch.manual_seed(0)
    params = CausalTransformerParams(n_layer=layers, n_head=2, n_embd=16, context=8, window=window)
    model = CausalTransformer(params, 3, 2, 1).eval()
    for p in model.parameters():  # O(1) outputs, so the tolerance means something
        torch.nn.init.normal_(p, std=p.shape[-1] ** -0.5)
    return model


@pytest.mark.parametrize("window", [1, 3, 8])
def test_stream_step_is_the_full_forward_pass(window: int) -> None:
    model = random_model(window)
    step = model.stream_step()
    assert step is not None
    tokens = torch.randn(4, 40, model.token_dim)
    keys = torch.zeros(step.cache_shape(4))
    values = torch.zeros_like(keys)
    start = torch.tensor([0, 0, 5, 0])  # sequence 2 restarts at step 5: it must not see steps 0..4
    outs = []
    with torch.no_grad():
        for t in range(40):
            out, keys, values = step(tokens[:, t], keys, values, torch.tensor([t]), start)
            outs.append(out)
        streamed = torch.stack(outs, dim=1)
        full = model(tokens)
        torch.testing.assert_close(streamed[[0, 1, 3]], full[[0, 1, 3]], atol=1e-5, rtol=0)
        torch.testing.assert_close(streamed[2, 5:], model(tokens[2:3, 5:])[0], atol=1e-5, rtol=0)


def test_an_ensembles_stream_step_is_its_mean() -> None:
    members = [random_model(), random_model()]
    torch.nn.init.normal_(members[1].head[0].weight)  # the members differ
    ensemble = Ensemble(members).eval()
    step = ensemble.stream_step()
    assert step is not None and step.cache_shape(4)[0] == 2
    tokens = torch.randn(4, 12, ensemble.token_dim)
    keys = torch.zeros(step.cache_shape(4))
    values = torch.zeros_like(keys)
    outs = []
    with torch.no_grad():
        for t in range(12):
            out, keys, values = step(
                tokens[:, t], keys, values, torch.tensor([t]), torch.zeros(4, dtype=torch.long)
            )
            outs.append(out)
        torch.testing.assert_close(torch.stack(outs, dim=1), ensemble(tokens), atol=1e-5, rtol=0)


def test_next_state_is_the_providers_arithmetic() -> None:
    """De-normalize, integrate the integrated channels (trapezoid) and clamp, as `NRDProvider.step` does."""
    projection = Projection(("x", "v", "w"), ("s.x", "s.v", "s.w"), (False,) * 3, ("u",), ("c.u",), (-1.0,), (1.0,),
                            {"flat": ()}, (-np.inf, -np.inf, -0.5), (np.inf, np.inf, 0.5), ((0, 1),))  # fmt: skip
    stats = {"state_mean": [0.0] * 3, "state_std": [1.0] * 3, "action_mean": [0.0], "action_std": [1.0],
             "delta_mean": [0.1, 0.2, 0.0], "delta_std": [2.0, 3.0, 1.0]}  # fmt: skip
    normalization = Normalization(**{k: tuple(v) for k, v in stats.items()}, delta_var_by_regime={})
    nrd = PhysicalNRD(normalization, projection, dt=0.1)
    z, delta = torch.randn(5, 3), torch.randn(5, 3)
    raw = z + delta * torch.tensor([2.0, 3.0, 1.0]) + torch.tensor([0.1, 0.2, 0.0])
    low, high = projection.state_bounds(torch.device("cpu"))  # type: ignore[misc]
    expected = torch.clamp(projection.integrate(z, raw, 0.1), low, high)
    torch.testing.assert_close(nrd.next_state(z, delta), expected)


def test_the_streaming_graph_runs_any_batch(exported: Path) -> None:
    """The exported graphs take any batch size; the stream's batch axis is the manifest's."""
    manifest = json.loads((exported / "manifest.json").read_text())
    session = ort.InferenceSession(str(exported / "nrd_stream.onnx"), providers=["CPUExecutionProvider"])
    n_s, n_a, n_c = len(manifest["state"]), len(manifest["action"]), manifest["context"]["width"]
    for batch in (1, 5):
        shape = [batch if d == "batch" else d for d in manifest["nrd_stream"]["inputs"]["keys"]["shape"]]
        feeds = {"z": np.zeros((batch, n_s), np.float32), "a": np.zeros((batch, n_a), np.float32),
                 "c": np.zeros((batch, n_c), np.float32), "keys": np.zeros(shape, np.float32),
                 "values": np.zeros(shape, np.float32), "pos": np.zeros(1, np.int64),
                 "start": np.zeros(batch, np.int64)}  # fmt: skip
        z_next, keys, _, pos = session.run(None, feeds)
        assert z_next.shape == (batch, n_s) and list(keys.shape) == shape and pos.tolist() == [1]


def test_apply_processing_incremental_drives_its_columns() -> None:
    processing = {"squash": "tanh", "mode": "incremental", "columns": [1, 0], "mean": [0.0, 0.0],
                  "scale": [0.1, 0.2], "low": [-1.0, -1.0], "high": [1.0, 0.15], "rate_limit": [None, None]}  # fmt: skip
    raw = np.array([[10.0, -10.0]])  # tanh: +1 on raw 0 (channel 1), -1 on raw 1 (channel 0)
    previous = np.array([[0.5, 0.1]])
    # raw 1 drives channel 0 within its own bounds: 0.5 - 0.2 = 0.3, capped at 0.15; raw 0 drives channel 1.
    np.testing.assert_allclose(apply_processing(processing, raw, previous), [[0.15, 0.2]], atol=1e-6)
