"""`abstractor run` end to end at the HMMWV smoke profile, and the TaskEnv contract on the simulator."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.data import dataset_path
from abstractor.dynamics.checkpoint import load_model, read_meta, save_weights
from abstractor.dynamics.train import selected_checkpoint, train_dir
from abstractor.env.backend_provider import BackendProvider
from abstractor.env.build import build_backend, build_task, derived_plugins
from abstractor.env.learn import history_length, learn_dir, reference_length
from abstractor.env.references import record_references
from abstractor.env.task_env import GymVectorEnv, TaskEnv
from abstractor.env.transfer import transfer_dir
from abstractor.spec import load_spec
from tests.conftest import ROOT

SPEC = ROOT / "specs" / "hmmwv.yaml"


@pytest.fixture
def smoke_run(hmmwv_smoke_run: tuple[Path, str]) -> tuple[Path, str]:
    return hmmwv_smoke_run


def test_run_writes_every_stage_and_the_report(smoke_run: tuple[Path, str]) -> None:
    runs, output = smoke_run
    spec = load_spec(SPEC, "smoke")
    for stage in ("collect", "train + select", "learn", "transfer", "report", "total"):
        assert stage in output
    # The transfer stage says what it does: the starts, each battery's steps and its end.
    assert "transfer: 2 rest-start references per regime" in output
    assert re.search(r"transfer: battery references: step \d+/31, \d+/6 episodes running, ETA", output)
    assert "transfer: battery references: 6 episodes done in" in output
    policy = learn_dir(spec, runs)
    for name in ("policy.pt", "policy.onnx", "throughput.json"):
        assert (policy / name).is_file(), name
    transfer = json.loads((transfer_dir(spec, runs) / "transfer.json").read_text())
    assert set(transfer["summary"]) == {"flat", "soft", "bumpy"}
    assert all(s["references"] == 2 for s in transfer["summary"].values())
    assert all(np.isfinite(r["xy_rmse"]) for r in transfer["references"])
    # The first battery again, inside the NRD the policy was trained in (named by the policy's done.json).
    nrd = transfer["nrd_battery"]
    trained_in = selected_checkpoint(train_dir(spec, runs))
    assert nrd["battery"] == "references" and Path(nrd["nrd"]) == trained_in
    assert json.loads((policy / "done.json").read_text())["nrd"] == str(trained_in)
    assert set(nrd["summary"]) == set(transfer["summary"]) and len(nrd["episodes"]) == len(
        transfer["references"]
    )
    assert [(e["regime"], e["seed"]) for e in nrd["episodes"]] == [
        (e["regime"], e["seed"]) for e in transfer["references"]
    ]
    assert all(np.isfinite(e["xy_rmse"]) for e in nrd["episodes"])
    assert [e["xy_rmse"] for e in nrd["episodes"]] != [e["xy_rmse"] for e in transfer["references"]]
    report = next(runs.glob("hmmwv/report-*/report.html"))
    page = report.read_text()
    assert "Closed-loop transfer" in page and "Throughput" in page and "transfer_bars.png" in page
    assert "Rendered frames of transfer rollouts" in page and list(report.parent.glob("frames/*.png"))
    assert "The same battery inside the NRD" in page
    assert (report.parent / "training.png").is_file() and "training.png" in page  # the NRD's curves


def test_run_again_reuses_every_stage_and_redo_reruns_from_the_stage(smoke_run: tuple[Path, str]) -> None:
    runs, _ = smoke_run
    spec = load_spec(SPEC, "smoke")
    done, result_json = learn_dir(spec, runs) / "done.json", transfer_dir(spec, runs) / "transfer.json"
    written = {path: path.stat().st_mtime_ns for path in (done, result_json)}
    result = CliRunner().invoke(app, ["run", str(SPEC), "-p", "smoke", "--runs-dir", str(runs)])
    assert result.exit_code == 0, result.output
    assert {path: path.stat().st_mtime_ns for path in written} == written  # transfer reused too
    assert "PPO iteration" not in result.output and "removing" not in result.output
    result = CliRunner().invoke(
        app, ["run", str(SPEC), "-p", "smoke", "--runs-dir", str(runs), "--redo", "transfer"]
    )
    assert result.exit_code == 0, result.output
    assert "redo transfer: removing" in result.output and transfer_dir(spec, runs).name in result.output
    assert done.stat().st_mtime_ns == written[done] and result_json.stat().st_mtime_ns != written[result_json]
    assert "closed-loop transfer" in result.output
    # Changing only the transfer section does not retrain the NRD or the policy.
    changed = load_spec(SPEC, "smoke", ["transfer.references_per_regime=1"])
    assert train_dir(spec, runs) == train_dir(changed, runs)
    assert learn_dir(spec, runs) == learn_dir(changed, runs)
    assert transfer_dir(spec, runs) != transfer_dir(changed, runs)
    assert train_dir(spec, runs) != train_dir(load_spec(SPEC, "smoke", ["training.seed=5"]), runs)


def test_learn_counts_diverged_nrd_states_per_iteration(smoke_run: tuple[Path, str]) -> None:
    runs, _ = smoke_run
    spec = load_spec(SPEC, "smoke")
    assert spec.learner is not None
    policy = learn_dir(spec, runs)
    summary = json.loads((policy / "learn_summary.json").read_text())
    steps = spec.learner.num_envs * int(spec.learner.params["num_steps_per_env"])
    assert summary["max_diverged_fraction"] == 0.01
    assert [r["iteration"] for r in summary["iterations"]] == [1, 2]
    for record in summary["iterations"]:
        assert (record["env_steps"], record["diverged"], record["nonfinite_reward"]) == (steps, 0, 0)
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(str(policy / "learner"))
    events.Reload()
    assert [e.value for e in events.Scalars("/nrd/diverged_fraction")] == [0.0, 0.0]
    (report,) = runs.glob("hmmwv/report-*/summary.json")
    assert json.loads(report.read_text())["learn"]["diverged"] == 0


def test_learn_stops_when_the_nrd_diverges(smoke_run: tuple[Path, str], tmp_path: Path) -> None:
    runs, _ = smoke_run
    spec = load_spec(SPEC, "smoke")
    for stage in (dataset_path(spec, runs).parent, train_dir(spec, runs)):
        shutil.copytree(stage, tmp_path / "hmmwv" / stage.name)
    # The smoke NRD with its output layer scaled by 1e30: its predicted states blow up.
    checkpoint = selected_checkpoint(train_dir(spec, tmp_path))
    model, meta = load_model(checkpoint)
    last = [m for m in model.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.mul_(1e30)
    save_weights(checkpoint, model, meta)
    result = CliRunner().invoke(app, ["learn", str(SPEC), "-p", "smoke", "--runs-dir", str(tmp_path)])
    assert result.exit_code == 2, result.output
    # The learner's console table shares the output; the error is its own line.
    pattern = r"^error: NRD states diverged in \d+\.\d % of env steps in PPO iteration 1 \(limit 1 %"
    assert re.search(pattern, result.output, re.MULTILINE), result.output[-2000:]
    assert "Traceback" not in result.output
    (record,) = json.loads((learn_dir(spec, tmp_path) / "learn_summary.json").read_text())["iterations"]
    assert record["diverged"] > 0.01 * record["env_steps"]


def test_task_env_vector_api_on_the_simulator(smoke_run: tuple[Path, str]) -> None:
    runs, _ = smoke_run
    spec = load_spec(SPEC, "smoke")
    meta = read_meta(selected_checkpoint(train_dir(spec, runs)))
    backend = build_backend(spec)
    derived = derived_plugins(spec, meta.projection)
    history = history_length(spec, int(meta.model_params["context"]))
    segments = record_references(spec, backend, meta.projection, derived, "flat", 2, reference_length(spec),
                                 history, seed=7)  # fmt: skip
    provider = BackendProvider(spec, backend, meta.projection, derived, tuple(spec.regimes), 2)
    task = build_task(spec, provider.layout, segments, 2, {"evaluation": True})
    env = GymVectorEnv(TaskEnv(task, provider))
    obs, _ = env.reset(seed=0)
    assert obs.shape == (2, task.n_obs) and obs.dtype == np.float32
    assert env.observation_space.contains(obs)
    # Replaying the reference's own commands from the warm start tracks it closely.
    first = segments[0]
    assert torch.allclose(provider.z[0], first.z[first.history - 1], atol=1e-6)
    for _ in range(3):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample() * 0)
        assert obs.shape == (2, task.n_obs) and reward.shape == (2,)
        assert terminated.dtype == bool and truncated.dtype == bool
        assert np.isfinite(obs).all()
    env.close()


def test_rest_start_recordings_are_simulated_once_and_read_back_from_the_cache(
    smoke_run: tuple[Path, str], tmp_path: Path
) -> None:
    runs, _ = smoke_run
    spec = load_spec(SPEC, "smoke")
    meta = read_meta(selected_checkpoint(train_dir(spec, runs)))
    backend = build_backend(spec)
    derived = derived_plugins(spec, meta.projection)
    made: list[int] = []
    make = backend.make
    backend.make = lambda *args: (made.append(1), make(*args))[1]  # type: ignore[method-assign]
    history, length = history_length(spec, int(meta.model_params["context"])), reference_length(spec)

    def record(cache: Path | None) -> list:
        return record_references(
            spec, backend, meta.projection, derived, "soft", 2, length, history, 7, cache
        )

    def same(a: list, b: list) -> bool:
        return [s.seed for s in a] == [s.seed for s in b] and all(
            torch.equal(x.z, y.z) and torch.equal(x.a, y.a) and torch.equal(x.commands, y.commands)
            and all(torch.equal(x.derived[k], y.derived[k]) for k in x.derived)
            for x, y in zip(a, b, strict=True)
        )  # fmt: skip

    simulated = record(None)
    made.clear()
    cache = tmp_path / "recordings"
    assert same(record(cache), simulated)
    files = sorted(cache.glob("*.npz"))
    assert len(files) == len(made) >= 2  # one file per simulation
    made.clear()
    assert same(record(cache), simulated) and not made  # nothing simulated again
    files[0].write_bytes(b"not a recording")  # a damaged file is simulated again and rewritten
    assert same(record(cache), simulated) and len(made) == 1
    assert sorted(cache.glob("*")) == files


def test_bench_measures_streaming_recompute_env_and_backend(
    smoke_run: tuple[Path, str], tmp_path: Path
) -> None:
    out, runs = tmp_path / "bench.json", tmp_path / "empty-runs"
    # The streaming variant of the smoke model in an empty runs dir: fresh weights, no dataset collected.
    args = ["bench", str(SPEC), "-p", "smoke", "-o", "model.params.window=4", "-o", "learner.nrd_context=null",
            "--runs-dir", str(runs), "--batch", "4,16", "--context", "4,8",
            "--envs", "8", "--seconds", "0", "--backend-seconds", "0.05", "--json", str(out)]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    bench = json.loads(out.read_text())
    assert {(r["context"], r["batch"], r["mode"]) for r in bench["passes"]} == {
        (c, b, m) for c in (4, 8) for b in (4, 16) for m in ("stream", "recompute")
    }
    assert all(r["passes_per_s"] > 0 and r["flops_per_pass"] > 0 for r in bench["passes"])
    assert len(bench["streaming_speedup"]) == 4
    assert bench["env"]["streaming"] and not bench["env"]["trained_weights"]
    assert "fresh weights" in result.output and not list(runs.rglob("dataset.zarr"))
    assert bench["env"]["dynamics_steps_per_s"] == pytest.approx(5 * bench["env"]["transitions_per_s"])
    assert set(bench["backend"]) == set(bench["nrd_over_backend"]) == {"flat", "soft", "bumpy"}
    assert "NRD / backend" in result.output and "speed-up" in result.output
    # A 5-member ensemble beside a single model, both fresh, measured back to back.
    members = bench["ensemble"]
    assert (
        members["members"] == 5 and members["single"]["members"] == 1 and members["ensemble"]["members"] == 5
    )
    assert members["ratio"] == pytest.approx(
        members["ensemble"]["dynamics_steps_per_s"] / members["single"]["dynamics_steps_per_s"]
    )
    assert members["ratio_to_ideal"] == pytest.approx(5 * members["ratio"])
    printed = " ".join(result.output.split())  # rich wraps lines at the terminal width
    assert "5-member ensemble" in printed and "x the ideal 1/5" in printed
    # The paper's throughput: the NRD env inside PPO, its update included, beside the pure env rate.
    learning = bench["learning"]
    assert learning["learner"] == "rsl_rl.ppo" and learning["timed_iterations"] == 2
    assert learning["dynamics_steps_per_s"] > 0
    assert learning["over_pure_env"] == pytest.approx(
        learning["dynamics_steps_per_s"] / bench["env"]["dynamics_steps_per_s"]
    )
    assert "inside rsl_rl.ppo (update included" in printed and "x the pure NRD env" in printed
    bad = CliRunner().invoke(app, ["bench", str(SPEC), "-p", "smoke", "--batch", "4,x"])
    assert bad.exit_code == 2 and "--batch must be comma-separated integers" in bad.output


def test_learn_prints_the_throughput_of_learning(smoke_run: tuple[Path, str]) -> None:
    """`abstractor learn` (cached here) prints the dynamics steps/s of PPO, update included."""
    runs, _ = smoke_run
    result = CliRunner().invoke(app, ["learn", str(SPEC), "-p", "smoke", "--runs-dir", str(runs)])
    assert result.exit_code == 0, result.output
    printed = " ".join(result.output.split())
    assert "dynamics steps/s inside the NRD, update included" in printed
