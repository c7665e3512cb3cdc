"""Copy the small JSON artifacts of a finished `abstractor run` into ``results/`` (with provenance).

    python scripts/record_results.py SPEC [-p PROFILE] [--runs DIR] [--out results]
    python scripts/record_results.py SPEC [-p PROFILE] --bench BENCH_JSON [--out results]
    python scripts/record_results.py SPEC [-p PROFILE] --evaluate EVAL_JSON | --refine | --probe

The first form writes ``<out>/<spec name>/<profile>/`` ("default" without ``-p``):

- ``transfer.json``: per battery its ``summary`` and its episodes, without the per-step lists (paths);
- ``nrd.json``: the checkpoint selection (``selection.json``), the selected epoch's one-step errors and
  open-loop err/dist and position RMSE per regime and horizon, and the same per epoch;
- ``learn.json``: the learner's iterations, diverged NRD states (``learn_summary.json``), its NRD
  throughput (``throughput.json``) and the learn stage's wall time when the run recorded it;
- ``stages.json``: the wall time of each stage as the report of the run recorded it.

The stage directories are found by the pipeline's own key functions, never by age. Every file carries
``provenance`` (the command, the stage keys, the commit, the machine). A missing stage exits 1 with a
sentence naming the command to run, before anything is written; each file is written to a temporary
name and renamed, so none is left half-written.

The second form copies an ``abstractor bench SPEC --json BENCH_JSON`` output to
``<out>/<spec name>/bench.json`` with provenance.

    python scripts/record_results.py SPEC [-p PROFILE] --evaluate EVAL_JSON

copies an ``abstractor evaluate SPEC --json EVAL_JSON`` output of the spec's current NRD (the
one-step loss, the teacher-forced one-step position RMSE of the trajectory's derived entry, the
open-loop err/dist per regime) to ``<out>/<spec name>/<profile>/evaluate.json`` with provenance.

    python scripts/record_results.py SPEC [-p PROFILE] --refine [-o learner.params.seed=N]

The third form records the finished rounds of ``abstractor refine SPEC`` and of its ``--control`` run
(whichever have rounds) into ``<out>/<spec name>/refine/<profile>/seed-<PPO seed>/{refine,control}.json``:
per round its transfer summaries, the slice's err/dist before and after (``held_out``: on the slice's
validation episodes), the Spearman calibration and the wall times. ``-o`` takes only the learner's
seed, the one setting the trust loop's acceptance varies.

    python scripts/record_results.py SPEC [-p PROFILE] --probe

copies the ranking ``abstractor probe SPEC`` wrote for the spec's current NRD (``probe.json``, without
each probe's sampled paths) to ``<out>/<spec name>/<profile>/probe.json`` with provenance.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from abstractor.data import dataset_path  # noqa: E402
from abstractor.data.metadata import collection_key  # noqa: E402
from abstractor.dynamics.train import train_key  # noqa: E402
from abstractor.env.learn import learn_key  # noqa: E402
from abstractor.env.transfer import transfer_key  # noqa: E402
from abstractor.errors import AbstractorError  # noqa: E402
from abstractor.pipeline import stage_dirs  # noqa: E402
from abstractor.spec import AbstractionSpec, load_spec  # noqa: E402
from abstractor.spec.source import SpecError  # noqa: E402

MAX_LIST = 16
"""Episode fields that are lists longer than this (per-step paths, references) are left out."""

MAX_BYTES = 200_000
"""No recorded file may be larger (a guard that the per-step data stayed out)."""


class RecordError(Exception):
    """A sentence for the user; the script exits 1 with it."""


def profile_name(profile: str | None) -> str:
    return profile or "default"


def run_command(spec_path: str, profile: str | None) -> str:
    """The pipeline command that produces the run of `spec_path` and `profile`."""
    return "abstractor run " + shlex.join([spec_path, *(["-p", profile] if profile else [])])


def record_command(spec_path: str, profile: str | None) -> str:
    """The command that records that run into ``results/``."""
    return "python scripts/record_results.py " + shlex.join(
        [spec_path, *(["-p", profile] if profile else [])]
    )


def _git(*args: str) -> str:
    try:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return ""


def machine() -> dict[str, Any]:
    """CPU model, cores, torch version and threads of the machine recording (and running) the run."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


def stage_keys(spec: AbstractionSpec) -> dict[str, str]:
    """The key of each cached stage of `spec`, from the pipeline's own key functions."""
    return {
        "collect": collection_key(spec),
        "train": train_key(spec),
        "learn": learn_key(spec),
        "transfer": transfer_key(spec),
    }


def provenance(
    spec: AbstractionSpec, spec_path: str, profile: str | None, command: str, argv: list[str]
) -> dict[str, Any]:
    head = _git("rev-parse", "HEAD").strip()
    return {
        "command": command,
        "recorded_by": "python scripts/record_results.py " + shlex.join(argv),
        "spec": spec_path,
        "profile": profile_name(profile),
        "keys": stage_keys(spec),
        "commit": head or None,
        "dirty": bool(_git("status", "--porcelain", "--untracked-files=no").strip()),
        "date": datetime.datetime.now(datetime.UTC).replace(microsecond=0).isoformat(),
        "machine": machine(),
    }


def _read(path: Path) -> Any:
    return json.loads(path.read_text())


def _slim(episode: dict[str, Any]) -> dict[str, Any]:
    """An episode without its long per-step lists."""
    return {k: v for k, v in episode.items() if not (isinstance(v, list) and len(v) > MAX_LIST)}


def transfer_payload(path: Path) -> dict[str, Any]:
    data = _read(path)
    batteries = data.get("batteries") or {
        "references": {"episodes": data["references"], "summary": data["summary"]}
    }
    payload: dict[str, Any] = {
        "batteries": {
            name: {
                **{k: v for k, v in b.items() if k != "episodes"},
                "episodes": [_slim(e) for e in b["episodes"]],
            }
            for name, b in batteries.items()
        }
    }
    nrd = data.get("nrd_battery")
    if nrd is not None:  # the first battery inside the policy's NRD
        payload["nrd_battery"] = {**nrd, "episodes": [_slim(e) for e in nrd["episodes"]]}
    return payload


def _epoch_row(record: dict[str, Any]) -> dict[str, Any]:
    return {
        k: record.get(k)
        for k in ("epoch", "train_loss", "val_loss", "score", "err_per_distance", "traj_rmse")
    }


def nrd_payload(train: Path) -> dict[str, Any]:
    selection = _read(train / "selection.json")
    history = [
        json.loads(line) for line in (train / "metrics.jsonl").read_text().splitlines() if line.strip()
    ]
    selected = next((h for h in history if h["epoch"] == selection["selected_epoch"]), None)
    if selected is None:
        raise RecordError(
            f"{train / 'metrics.jsonl'} has no record of the selected epoch {selection['selected_epoch']}"
        )
    keep = ("epoch", "val_loss", "score", "one_step", "err_per_distance", "traj_rmse", "barely_moving")
    return {
        "selection": selection,
        "selected": {k: selected.get(k) for k in keep},
        "epochs": [_epoch_row(h) for h in history],
        "units": {
            "err_per_distance": "fraction (traj_rmse / mean ground-truth path length), per regime and horizon (s)",
            "traj_rmse": "m, per regime and horizon (s)",
            "one_step": "loss, and the RMSE of each state channel's one-step delta in its own units",
        },
    }


def learn_payload(policy: Path, times: dict[str, float] | None) -> dict[str, Any]:
    summary = _read(policy / "learn_summary.json")
    rows = [r for r in summary["iterations"] if r["iteration"] != "all"]
    env_steps = sum(int(r["env_steps"]) for r in summary["iterations"])
    diverged = sum(int(r["diverged"]) for r in summary["iterations"])
    throughput = _read(policy / "throughput.json") if (policy / "throughput.json").is_file() else None
    return {
        "iterations": len(rows),
        "env_steps": env_steps,
        "diverged": diverged,
        "nonfinite_reward": sum(int(r["nonfinite_reward"]) for r in summary["iterations"]),
        "diverged_fraction": diverged / env_steps if env_steps else 0.0,
        "worst_diverged_fraction": max(
            (float(r["diverged_fraction"]) for r in summary["iterations"]), default=0.0
        ),
        "max_diverged_fraction": summary.get("max_diverged_fraction"),
        "time_s": None if times is None else times.get("learn"),
        "throughput": throughput,
    }


def stages_payload(times: dict[str, float] | None) -> dict[str, Any]:
    return {
        "times_s": times,
        "note": "wall time of each stage in the `abstractor run` that wrote the report; a stage cached "
        "by an earlier invocation shows its look-up time; null when the run wrote no report",
    }


def _require(path: Path, stage: str, spec_path: str, profile: str | None) -> Path:
    if not path.is_file():
        raise RecordError(
            f"the {stage} stage of {spec_path} (profile {profile_name(profile)}) is not finished "
            f"({path} is missing); run `{run_command(spec_path, profile)}` first"
        )
    return path


def _dumps(payload: dict[str, Any]) -> str:
    return json.dumps(payload, indent=1, sort_keys=True, allow_nan=True) + "\n"


def write_all(files: dict[Path, dict[str, Any]]) -> None:
    """Write every file via a temporary name and a rename, after checking all their sizes."""
    texts = {path: _dumps(payload) for path, payload in files.items()}
    for path, text in texts.items():
        if len(text.encode()) > MAX_BYTES:
            raise RecordError(
                f"{path} would be {len(text.encode()):,} bytes (limit {MAX_BYTES:,}); nothing written"
            )
    for path, text in texts.items():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
        tmp.write_text(text)
        os.replace(tmp, path)


def record_run(spec_path: str, profile: str | None, runs: Path, out: Path, argv: list[str]) -> list[Path]:
    """Read the finished run of `spec_path`/`profile` under `runs` and write its artifacts under `out`."""
    spec = load_spec(spec_path, profile)
    dirs = stage_dirs(spec, runs)
    _require(dataset_path(spec, runs) / "zarr.json", "collect", spec_path, profile)
    _require(dirs["train"] / "selection.json", "train", spec_path, profile)
    _require(dirs["learn"] / "learn_summary.json", "learn", spec_path, profile)
    _require(dirs["transfer"] / "transfer.json", "transfer", spec_path, profile)
    report = dirs["report"] / "summary.json"
    times = _read(report).get("times") if report.is_file() else None
    prov = provenance(spec, spec_path, profile, run_command(spec_path, profile), argv)
    target = out / spec.name / profile_name(profile)
    files = {
        target / "transfer.json": {
            "provenance": prov,
            **transfer_payload(dirs["transfer"] / "transfer.json"),
        },
        target / "nrd.json": {"provenance": prov, **nrd_payload(dirs["train"])},
        target / "learn.json": {"provenance": prov, **learn_payload(dirs["learn"], times)},
        target / "stages.json": {"provenance": prov, **stages_payload(times)},
    }
    write_all(files)
    return list(files)


def record_bench(spec_path: str, profile: str | None, bench: Path, out: Path, argv: list[str]) -> list[Path]:
    """Copy an ``abstractor bench --json`` output of `spec_path` to ``<out>/<name>/bench.json``."""
    spec = load_spec(spec_path, profile)
    if not bench.is_file():
        raise RecordError(
            f"{bench} does not exist; run `abstractor bench {shlex.join([spec_path, *(['-p', profile] if profile else [])])}"
            f" --json {bench}` first"
        )
    data = _read(bench)
    if data.get("spec") != spec.name:
        raise RecordError(f"{bench} benchmarks spec '{data.get('spec')}', not '{spec.name}' ({spec_path})")
    command = "abstractor bench " + shlex.join(
        [spec_path, *(["-p", profile] if profile else []), "--json", str(bench)]
    )
    target = out / spec.name / "bench.json"
    write_all({target: {"provenance": provenance(spec, spec_path, profile, command, argv), **data}})
    return [target]


def record_evaluate(
    spec_path: str, profile: str | None, evaluation: Path, out: Path, argv: list[str]
) -> list[Path]:
    """Copy an ``abstractor evaluate --json`` output of `spec_path`'s current NRD to ``<out>/<name>/<profile>/evaluate.json``."""
    from abstractor.dynamics.train import train_key

    spec = load_spec(spec_path, profile)
    options = [spec_path, *(["-p", profile] if profile else [])]
    if not evaluation.is_file():
        raise RecordError(
            f"{evaluation} does not exist; run `abstractor evaluate {shlex.join(options)} --json {evaluation}` first"
        )
    data = _read(evaluation)
    key = train_key(spec)
    if f"nrd-{key}" not in str(data.get("checkpoint", "")):
        raise RecordError(
            f"{evaluation} evaluates {data.get('checkpoint')}, not the current NRD nrd-{key} of {spec_path}"
        )
    command = "abstractor evaluate " + shlex.join([*options, "--json", str(evaluation)])
    target = out / spec.name / profile_name(profile) / "evaluate.json"
    write_all({target: {"provenance": provenance(spec, spec_path, profile, command, argv), **data}})
    return [target]


def learner_seed(spec: AbstractionSpec) -> int:
    """The PPO seed of `spec`: its learner plugin's validated ``seed`` param (0 without one)."""
    from abstractor import registry as reg
    from abstractor.registry import validate_params

    if spec.learner is None:
        return 0
    params = validate_params(reg.learners.get(spec.learner.plugin).params, spec.learner.params)
    return int(getattr(params, "seed", 0))


def _round_payload(record: dict[str, Any]) -> dict[str, Any]:
    keep = ("round", "control", "transfer", "transfer_in_nrd", "before", "held_out", "after", "slice_episodes",
            "policy_init", "learner_params", "wall_s", "policy", "nrd")  # fmt: skip
    return {k: record[k] for k in keep if k in record}


def refine_rounds(spec: AbstractionSpec, runs: Path, control: bool) -> list[dict[str, Any]]:
    """Round 0 (the base transfer) and every finished round of one refine run; [] without a round."""
    from abstractor.refine import refine_dir

    out = refine_dir(spec, runs, control)
    finished = sorted(out.glob("round-*/round.json"), key=lambda p: int(p.parent.name.split("-")[1]))
    if not finished:
        return []
    base = stage_dirs(spec, runs)["transfer"] / "transfer.json"
    batteries = _read(base)["batteries"] if base.is_file() else {}
    zero = {"round": 0, "control": control,
            "transfer": {name: battery["summary"] for name, battery in batteries.items()}}  # fmt: skip
    summary = out / "refine.json"
    if summary.is_file():
        zero = {**zero, **_read(summary)["rounds"][0]}
    return [_round_payload(zero), *(_round_payload(_read(p)) for p in finished)]


def record_refine(spec_path: str, profile: str | None, overrides: list[str], runs: Path, out: Path,
                  argv: list[str]) -> list[Path]:  # fmt: skip
    """Record the refine and control rounds of `spec_path`/`profile` (with the learner-seed override)."""
    other = [o for o in overrides if not o.startswith("learner.params.seed=")]
    if other:
        raise RecordError(f"--refine records one PPO seed at a time; only -o learner.params.seed=N is "
                          f"accepted, not {other}")  # fmt: skip
    spec = load_spec(spec_path, profile, overrides)
    seed = learner_seed(spec)
    target = out / spec.name / "refine" / profile_name(profile) / f"seed-{seed}"
    options = [spec_path, *(["-p", profile] if profile else []), *(x for o in overrides for x in ("-o", o))]
    files: dict[Path, dict[str, Any]] = {}
    for control, name in ((False, "refine"), (True, "control")):
        rounds = refine_rounds(spec, runs, control)
        if rounds:
            command = "abstractor refine " + shlex.join([*options, *(["--control"] if control else [])])
            prov = provenance(spec, spec_path, profile, command, argv)
            files[target / f"{name}.json"] = {"provenance": prov, "ppo_seed": seed, "control": control,
                                              "rounds": rounds}  # fmt: skip
    if not files:
        raise RecordError(f"no refine round of {spec_path} (profile {profile_name(profile)}, PPO seed {seed}) "
                          f"is finished; run `abstractor refine {shlex.join(options)}` first")  # fmt: skip
    write_all(files)
    return list(files)


def record_probe(spec_path: str, profile: str | None, runs: Path, out: Path, argv: list[str]) -> list[Path]:
    """Copy `spec_path`'s ``abstractor probe`` ranking of its current NRD to ``<out>/<name>/<profile>/probe.json``."""
    from abstractor.probe import probe_dir

    spec = load_spec(spec_path, profile)
    options = [spec_path, *(["-p", profile] if profile else [])]
    source = probe_dir(spec, runs) / "probe.json"
    if not source.is_file():
        raise RecordError(f"{source} does not exist; run `abstractor probe {shlex.join(options)}` first")
    data = _read(source)
    key = train_key(spec)
    if Path(str(data.get("checkpoint", ""))).parent.name != f"nrd-{key}":
        raise RecordError(
            f"{source} probes {data.get('checkpoint')}, not the current NRD nrd-{key} of {spec_path}"
        )
    if not isinstance(data.get("probes"), list) or not isinstance(data.get("starts"), dict):
        raise RecordError(
            f"{source} holds no probe ranking; run `abstractor probe {shlex.join(options)}` again"
        )
    data["probes"] = [
        {k: v for k, v in p.items() if k not in ("path_sim", "path_nrd")} for p in data["probes"]
    ]
    # The settings the ranking was made with, so that the command reproduces it.
    settings = ["--seconds", f"{data.get('seconds'):g}", "--levels", str(data.get("levels"))]
    settings += [x for regime in data["starts"] for x in ("--regime", regime)]
    command = "abstractor probe " + shlex.join([*options, *settings])
    target = out / spec.name / profile_name(profile) / "probe.json"
    write_all({target: {"provenance": provenance(spec, spec_path, profile, command, argv), **data}})
    return [target]


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("spec", help="the spec file the run was made with, e.g. specs/hmmwv.yaml")
    parser.add_argument("-p", "--profile", default=None, help="the profile of the run (none: default)")
    parser.add_argument("--runs", type=Path, default=Path("runs"), help="root of the run directories")
    parser.add_argument("--out", type=Path, default=Path("results"), help="root of the recorded results")
    parser.add_argument(
        "--bench", type=Path, default=None, help="record this `abstractor bench --json` output instead"
    )
    parser.add_argument(
        "--evaluate", type=Path, default=None, help="record this `abstractor evaluate --json` output instead"
    )
    parser.add_argument(
        "--refine", action="store_true", help="record the spec's `abstractor refine` rounds (and --control's)"
    )
    parser.add_argument(
        "--probe", action="store_true", help="record `abstractor probe`'s ranking of the current NRD"
    )
    parser.add_argument("-o", "--override", action="append", default=[],
                        help="with --refine: learner.params.seed=N (repeatable flag, one seed)")  # fmt: skip
    args = parser.parse_args(argv)
    try:
        if args.override and not args.refine:
            raise RecordError("-o is only for --refine (learner.params.seed=N)")
        if args.refine:
            written = record_refine(args.spec, args.profile, args.override, args.runs, args.out, argv)
        elif args.probe:
            written = record_probe(args.spec, args.profile, args.runs, args.out, argv)
        elif args.evaluate is not None:
            written = record_evaluate(args.spec, args.profile, args.evaluate, args.out, argv)
        elif args.bench is not None:
            written = record_bench(args.spec, args.profile, args.bench, args.out, argv)
        else:
            written = record_run(args.spec, args.profile, args.runs, args.out, argv)
    except (RecordError, AbstractorError, SpecError) as exc:
        print(f"record_results: {exc}", file=sys.stderr)
        return 1
    for path in written:
        print(f"wrote {path} ({path.stat().st_size:,} bytes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
