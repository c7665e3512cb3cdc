"""`abstractor search` on the HMMWV smoke profile: end to end, two workers on a real PostgreSQL server,
crashed trials and a worker killed with SIGKILL."""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState
from pydantic import BaseModel, ConfigDict
from typer.testing import CliRunner

from abstractor import registry as reg
from abstractor.cli.main import app
from abstractor.data import collect, collection_key
from abstractor.dynamics.train import train_key
from abstractor.env.learn import learn_dir
from abstractor.env.transfer import transfer_dir
from abstractor.errors import UsageError
from abstractor.search import SearchSpace, SpecSource, search_dir
from abstractor.search.hierarchy import seeded, transfer_value
from abstractor.search.run import search_key
from abstractor.search.space import compile_candidate
from abstractor.search.study import counted, is_surplus, open_storage, requeue
from abstractor.search.worker import Worker
from abstractor.spec import SpecError, load_spec
from abstractor.spec.models import TransferMetric
from abstractor.spec.sections import LearnerSection
from tests.conftest import ROOT

SPEC = ROOT / "specs" / "hmmwv.yaml"
SMOKE = SpecSource(SPEC, "smoke")
ABSTRACTOR = [sys.executable, "-m", "abstractor"]
FZ = ["Fz_fl", "Fz_fr", "Fz_rl", "Fz_rr"]
WHEELS = ["w_fl", "w_fr", "w_rl", "w_rr"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A runs directory holding the smoke dataset that every candidate trains on."""
    runs = tmp_path_factory.mktemp("search-runs")
    collect(load_spec(SPEC, "smoke"), runs)
    return runs


def copy_dataset(dataset: Path, to: Path) -> Path:
    """A fresh runs directory with the collected dataset only (no trained candidate)."""
    for data in (dataset / "hmmwv").glob("data-*"):
        shutil.copytree(data, to / "hmmwv" / data.name)
    return to


def load_study(runs: Path, name: str | None = None, storage: str | None = None) -> optuna.Study:
    spec = load_spec(SPEC, "smoke")
    url = storage or f"sqlite:///{search_dir(spec, runs) / 'study.db'}"
    names = optuna.get_all_study_names(url)
    return optuna.load_study(study_name=name or names[0], storage=url)


# --------------------------------------------------------------------------- the space, no training


def test_candidates_compile_into_specs_that_share_one_dataset() -> None:
    base = SMOKE.load()
    space = SearchSpace.of(base)
    assert [d.name for d in space.dimensions] == [
        "group.normal_forces",
        "group.wheel_speeds",
        "context",
        "history",
    ]
    grid = space.grid()
    assert len(grid) == space.size == 16 and grid[0] == space.base()
    specs = [compile_candidate(SMOKE, space, params, budget=True) for params in grid]
    # One dataset for every candidate: collection does not depend on state, action or context.
    assert {collection_key(s) for s in specs} == {collection_key(base)}
    assert len({train_key(s) for s in specs}) == 16
    own = specs[0]
    assert [c.name for c in own.state] == [c.name for c in base.state] and own.context == base.context
    assert train_key(own) == train_key(base)
    small = compile_candidate(SMOKE, space, {**space.base(), "group.normal_forces": False, "context": False,
                                             "history": 4}, budget=True)  # fmt: skip
    assert [c.name for c in small.state] == [c.name for c in base.state if c.name not in FZ]
    assert small.context == {} and all(r.context == {} for r in small.regimes.values())
    assert small.model is not None and small.model.params["context"] == 4 and small.search is None


def test_constraints_and_bad_search_sections() -> None:
    space = SearchSpace.of(SMOKE.load(["search.min_groups_kept=1"]))
    assert len(space.grid()) == 12
    assert "fewer than search.min_groups_kept=1" in (
        space.violation({**space.base(), "group.normal_forces": False, "group.wheel_speeds": False}) or ""
    )
    bad = {
        "search.groups={a: [vx, nope]}": "search.groups.a[1]: unknown state channel 'nope'",
        "search.groups={a: [vx], b: [vx]}": "state channel 'vx' is already in group 'a'",
        "search.min_groups_kept=3": "only 2 optional groups are declared, fewer than 3",
        "search.history=[4, 4]": "search.history: candidate values must be unique",
        "search.sampler=annealing": "search.sampler",
    }
    for override, message in bad.items():
        with pytest.raises(SpecError) as info:
            load_spec(SPEC, "smoke", [override])
        assert message in str(info.value), override
    with pytest.raises(SpecError, match="no context variables to leave out"):
        load_spec(
            SPEC, "smoke", ["context={}", *[f"regimes.{r}.context={{}}" for r in ("flat", "soft", "bumpy")]]
        )


def test_state_dim_counts_learned_channels_only() -> None:
    """An integrated channel (``integral_of``) is not learned: the arm's integrated-q candidate learns 4 of 8,
    and search.max_state_dim rules on that count, like the state-dimension objective."""
    source = SpecSource(ROOT / "specs" / "arm.yaml", "smoke")
    space = SearchSpace.of(source.load())
    for option in ("retained", "integrated"):
        params = {**space.base(), "alt.q": option}
        spec = compile_candidate(source, space, params, budget=True)
        learned = sum(channel.integral_of is None for channel in spec.state)
        assert space.state_dim(params) == learned == (8 if option == "retained" else 4)
    limited = SearchSpace.of(source.load(["search.max_state_dim=4"]))
    assert [p["alt.q"] for p in limited.grid()] == ["integrated"]


def test_cli_refuses_bad_input_in_one_sentence(tmp_path: Path) -> None:
    cases = {
        ("-o", "search=null"): "spec 'hmmwv' has no search section",
        ("--storage", "nowhere"): "is not a database URL",
        ("--study", "a b"): "--study 'a b' must be",
        (
            "-o",
            "search.model_sizes={a: {n_head: 2}, b: {bogus: 1}}",
        ): "is not a valid spec: model.params.bogus",
    }
    for args, message in cases.items():
        result = CliRunner().invoke(
            app, ["search", str(SPEC), "-p", "smoke", "--runs-dir", str(tmp_path), *args]
        )
        assert result.exit_code == 2, result.output
        assert message in result.output and "Traceback" not in result.output


def test_budget_counts_retries_once_and_marks_surplus() -> None:
    study = optuna.create_study(directions=["minimize"] * 3)
    dist = {"x": optuna.distributions.CategoricalDistribution((1, 2))}
    add = study.add_trial
    add(optuna.create_trial(state=TrialState.COMPLETE, params={"x": 1}, distributions=dist, values=[1, 1, 1]))
    add(optuna.create_trial(state=TrialState.FAIL, params={"x": 2}, distributions=dist))
    add(optuna.create_trial(state=TrialState.WAITING, params={"x": 2}, distributions=dist,
                            system_attrs={"failed_trial": 1, "retry_history": [1]}))  # fmt: skip
    add(
        optuna.create_trial(
            state=TrialState.PRUNED, params={"x": 1}, distributions=dist, user_attrs={"surplus": True}
        )
    )
    trials = study.get_trials()
    assert [t.number for t in counted(trials)] == [0, 2]
    assert not is_surplus(trials, 2, 2) and is_surplus(trials, 3, 2) and is_surplus(trials, 4, 2)


def test_an_interrupted_trial_is_queued_again() -> None:
    study = optuna.create_study(directions=["minimize"] * 3)
    trial = study.ask()
    trial.suggest_categorical("history", (8, 4))
    requeue(study, trial)  # what a worker does on Ctrl-C, before the trial is failed
    study.tell(trial, state=TrialState.FAIL)
    trials = study.get_trials()
    assert [t.state for t in trials] == [TrialState.FAIL, TrialState.WAITING]
    assert trials[1].params == trials[0].params and [t.number for t in counted(trials)] == [1]


def test_gate_and_transfer_metric() -> None:
    study = optuna.create_study(directions=["minimize"] * 3)
    worker = Worker(
        SMOKE, SearchSpace.of(SMOKE.load(["search.transfer_metric=null"])), Path("unused"), study, 4
    )
    spec = SMOKE.load()
    assert worker.gate(spec, 0.3) == (False, "level 3 off (no search.transfer_metric)")
    worker.space = SearchSpace.of(SMOKE.load(["search.transfer_metric={column: median_xy_rmse}"]))
    assert worker.gate(spec, 0.3)[0]  # the first trial is the best so far
    dist = {"x": optuna.distributions.CategoricalDistribution((1,))}
    study.add_trial(optuna.create_trial(state=TrialState.COMPLETE, params={"x": 1}, distributions=dist,
                                        values=[0.1, 1, 1]))  # fmt: skip
    assert worker.gate(spec, 0.15) == (True, "passed: S 0.15 <= 1.5 x best 0.1")
    assert worker.gate(spec, 0.2) == (False, "stopped at level 2: S 0.2 > 1.5 x best 0.1")
    data = {
        "batteries": {
            "references": {"summary": {"flat": {"median_xy_rmse": 0.2}, "soft": {"median_xy_rmse": 0.4}}}
        }
    }
    value, rows, battery = transfer_value(data, TransferMetric(column="median_xy_rmse"))
    assert value == pytest.approx(0.3) and rows == {"flat": 0.2, "soft": 0.4} and battery == "references"
    with pytest.raises(UsageError, match="no column 'success' \\(columns: median_xy_rmse\\)"):
        transfer_value(data, TransferMetric(column="success"))


# --------------------------------------------------------------------------- end to end


def test_smoke_search_end_to_end(dataset: Path) -> None:
    """The CI smoke search: 3 trials, level 3 for the best-so-far, ranking, best spec, deletion table, plots."""
    args = ["search", str(SPEC), "-p", "smoke", "--runs-dir", str(dataset), "--n-trials", "3",
            "-o", "search.level3_factor=1.0"]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    out = result.output
    assert "ranking" in out and "deletion tests of the best candidate" in out and "optuna-dashboard" in out
    study = load_study(dataset)
    trials = study.get_trials()
    assert [t.number for t in trials] == [0, 1, 2] and all(t.state == TrialState.COMPLETE for t in trials)
    space = SearchSpace.of(SMOKE.load())
    assert trials[0].params == space.base()
    assert len({tuple(sorted(t.params.items())) for t in trials}) == 3  # the grid never repeats
    for t in trials:
        level2 = t.user_attrs["level2"]
        dropped = [g for g in ("normal_forces", "wheel_speeds") if not t.params[f"group.{g}"]]
        assert t.values[0] == level2["score"] and math.isfinite(t.values[0]) and t.values[1] > 0
        assert t.values[2] == 15 - 4 * len(dropped) == level2["state_dim"]
        assert set(level2["err_per_distance"]) == {"flat", "soft"}
        # Level 3 ran exactly for the trials whose S was the best so far (factor 1.0).
        best_before = min([u.values[0] for u in trials if u.number < t.number], default=math.inf)
        assert (t.user_attrs["level"] == 3) == (t.values[0] <= best_before)
        assert t.user_attrs["gate"].startswith(
            "passed" if t.user_attrs["level"] == 3 else "stopped at level 2"
        )
        if t.user_attrs["level"] == 3:
            level3 = t.user_attrs["level3"]
            assert set(level3["rows"]) == {"flat", "soft", "bumpy"} and math.isfinite(level3["value"])
    summary_dir = search_dir(SMOKE.load(), dataset) / study.study_name
    summary = json.loads((summary_dir / "summary.json").read_text())
    fronts = [r["front"] for r in summary["ranking"]]
    assert fronts == sorted(fronts) and fronts[0] == 1
    best = summary["best"]
    # The best spec is a full spec: it loads, has the best candidate's channels and the spec's own training.
    best_spec = load_spec(summary_dir / "best.yaml")
    kept = [c.name for c in SMOKE.load().state if c.name not in space.dropped_channels(best["params"])]
    assert [c.name for c in best_spec.state] == kept and best_spec.search is None
    assert best_spec.training == SMOKE.load().training and best_spec.name == "hmmwv"
    # Deletion table: one row per kept group of the best candidate, and one without its context.
    deletion = json.loads((summary_dir / "deletion.json").read_text())
    expected = [*space.kept_groups(best["params"]), *(["context"] if best["params"]["context"] else [])]
    assert [row["deleted"] for row in deletion] == ["", *expected]
    for row in deletion[1:]:
        assert (
            not row["error"]
            and math.isfinite(row["metrics"]["score"])
            and row["candidate"] != best["candidate"]
        )
        assert row["state_dim"] == best["state_dim"] - (4 if row["deleted"] != "context" else 0)
        assert row["deleted"] in out
        # Deletion level 2: a transfer is shown only when a trial of the study measured that candidate.
        measured = [t.user_attrs["level3"]["value"] for t in trials
                    if t.user_attrs["candidate"] == row["candidate"] and "level3" in t.user_attrs]  # fmt: skip
        transfer = row["metrics"]["transfer"]
        assert transfer == measured[0] if measured else transfer is None  # NaN is written as null
    for name in ("pareto.png", "history.png", "importances.png"):
        assert (summary_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert (summary_dir / "report.html").is_file() and len(
        (summary_dir / "trials.csv").read_text().splitlines()
    ) == 4

    # The budget is the study's: asking for 4 trials adds exactly one; nothing measured is measured again.
    again = CliRunner().invoke(app, [*args[:7], "4", "-o", "search.max_level=2", "--no-deletion"])
    assert again.exit_code == 0, again.output
    trials = load_study(dataset).get_trials()
    assert [t.number for t in trials] == [0, 1, 2, 3] and trials[3].user_attrs["level"] == 2
    assert trials[3].user_attrs["gate"] == "level 3 off (search.max_level 2)"


def test_level3_learns_one_policy_per_learner_seed_and_ranks_their_mean(
    dataset: Path, tmp_path: Path
) -> None:
    runs = copy_dataset(dataset, tmp_path / "runs")
    args = ["search", str(SPEC), "-p", "smoke", "--runs-dir", str(runs), "--n-trials", "1", "--no-deletion",
            "-o", "search.groups={}", "-o", "search.history=[]", "-o", "search.level3_seeds=2"]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "learner seed 2/2" in result.output
    spec = load_spec(SPEC, "smoke", ["search.groups={}", "search.history=[]", "search.level3_seeds=2"])
    study = optuna.load_study(
        study_name=f"hmmwv-{search_key(spec)}", storage=f"sqlite:///{search_dir(spec, runs) / 'study.db'}"
    )
    (trial,) = study.get_trials()
    level3 = trial.user_attrs["level3"]
    seeds = level3["seeds"]
    assert [s["seed_offset"] for s in seeds] == [0, 1] and len({s["policy_dir"] for s in seeds}) == 2
    metric = spec.search.transfer_metric  # type: ignore[union-attr]
    base = compile_candidate(SMOKE, SearchSpace.of(spec), trial.params, budget=True)
    for offset, measured in enumerate(seeds):
        policy = learn_dir(seeded(base, offset), runs)
        assert measured["policy_dir"] == str(policy)  # seed offset 0 is the spec's own policy
        data = json.loads((transfer_dir(seeded(base, offset), runs) / "transfer.json").read_text())
        assert measured["value"] == transfer_value(data, metric)[0]
    values = [s["value"] for s in seeds]
    assert level3["value"] == pytest.approx(sum(values) / 2)
    assert level3["spread"] == pytest.approx(abs(values[0] - values[1]) / math.sqrt(2))
    assert level3["rows"] == pytest.approx(
        {g: (seeds[0]["rows"][g] + seeds[1]["rows"][g]) / 2 for g in level3["rows"]}
    )
    assert "±" in result.output  # the ranking shows the mean and its spread
    with (search_dir(spec, runs) / study.study_name / "trials.csv").open() as handle:
        (row,) = csv.DictReader(handle)
    assert float(row["transfer"]) == level3["value"] and float(row["transfer_spread"]) == level3["spread"]
    # One seed is the default and keeps the search's key; several make a study of their own.
    assert search_key(load_spec(SPEC, "smoke", ["search.level3_seeds=1"])) == search_key(
        load_spec(SPEC, "smoke")
    )
    assert search_key(spec) != search_key(load_spec(SPEC, "smoke", ["search.groups={}", "search.history=[]"]))


class SeedlessParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    iterations: int = 1


def test_level3_seeds_need_a_learner_with_a_seed() -> None:
    spec = SMOKE.load()
    assert seeded(spec, 0) is spec
    assert seeded(spec, 2).learner.params["seed"] == 2 and spec.learner.params.get("seed", 0) == 0  # type: ignore[union-attr]
    reg.learners.add("toy.seedless", object, params=SeedlessParams)
    try:
        seedless = spec.model_copy(update={"learner": LearnerSection(plugin="toy.seedless")})
        with pytest.raises(UsageError, match=r"the learner 'toy\.seedless' has no seed param to vary"):
            seeded(seedless, 1)
    finally:
        reg.learners.remove("toy.seedless")


@pytest.fixture(scope="module")
def postgres() -> Iterator[str]:
    """A throwaway PostgreSQL server on a free port of 127.0.0.1 (trust auth); its URL."""
    bins = sorted(Path("/usr/lib/postgresql").glob("*/bin"), key=lambda p: int(p.parent.name))
    if not bins or not (bins[-1] / "initdb").is_file() or not (bins[-1] / "pg_ctl").is_file():
        pytest.skip("PostgreSQL server binaries are missing (apt-get install postgresql)")
    bindir = bins[-1]
    root = Path(tempfile.mkdtemp(prefix="abstractor-pg-"))
    as_user: list[str] = []
    if os.geteuid() == 0:  # the server refuses to run as root
        shutil.chown(root, "postgres", "postgres")
        as_user = ["runuser", "-u", "postgres", "--"]
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    data = root / "data"
    run = dict(check=True, capture_output=True, text=True)
    subprocess.run([*as_user, str(bindir / "initdb"), "-D", str(data), "-A", "trust", "-U", "postgres",
                    "--no-sync", "-E", "UTF8"], **run)  # fmt: skip
    options = f"-p {port} -k {root} -c listen_addresses=127.0.0.1 -c fsync=off -c max_connections=100"
    subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-o", options, "-l", str(root / "log"),
                    "-w", "start"], **run)  # fmt: skip
    try:
        yield f"postgresql://postgres@127.0.0.1:{port}/postgres"
    finally:
        subprocess.run([*as_user, str(bindir / "pg_ctl"), "-D", str(data), "-m", "immediate", "stop"],
                       capture_output=True)  # fmt: skip
        shutil.rmtree(root, ignore_errors=True)


def worker_command(runs: Path, *extra: str) -> list[str]:
    return [*ABSTRACTOR, "search", str(SPEC), "-p", "smoke", "--runs-dir", str(runs), "--no-deletion",
            "-o", "search.max_level=2", *extra]  # fmt: skip


def test_two_workers_share_one_postgresql_study(dataset: Path, postgres: str, tmp_path: Path) -> None:
    runs = copy_dataset(dataset, tmp_path / "runs")
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = worker_command(runs, "--storage", postgres, "--study", "two-workers", "--n-trials", "4")
    logs = [
        tmp_path / f"worker-{i}.log" for i in range(2)
    ]  # files, not pipes: neither can block on a full pipe
    workers = []
    try:
        for log in logs:
            with log.open("w") as handle:
                workers.append(subprocess.Popen(command, stdout=handle, stderr=subprocess.STDOUT, env=env))
        for w in workers:
            w.wait(timeout=600)
    finally:
        for w in workers:
            w.kill()
            w.wait()
    outputs = [log.read_text() for log in logs]
    for w, output in zip(workers, outputs, strict=True):
        assert w.returncode == 0, output
    shared = optuna.load_study(study_name="two-workers", storage=postgres).get_trials()
    numbers = [t.number for t in shared]
    assert sorted(numbers) == list(range(len(numbers))) and len(set(numbers)) == len(numbers)
    assert all(t.state == TrialState.COMPLETE for t in counted(shared)) and len(counted(shared)) == 4
    assert not [t for t in shared if t.state in (TrialState.RUNNING, TrialState.WAITING)]
    # Each worker waited for the study to be complete and printed all of it.
    for output in outputs:
        assert "trials: 4 complete" in output and "ranking" in output, output
    single = subprocess.run(worker_command(runs, "--storage", postgres, "--study", "one-worker", "--n-trials", "4"),
                            capture_output=True, text=True, env=env)  # fmt: skip
    assert single.returncode == 0, single.stdout + single.stderr
    alone = optuna.load_study(study_name="one-worker", storage=postgres).get_trials()
    assert len(counted(alone)) == len(counted(shared)) == 4
    assert {t.number: t.params for t in counted(alone)} == {t.number: t.params for t in counted(shared)}


def test_failed_trials_are_recorded_and_the_study_goes_on(dataset: Path) -> None:
    # Two candidates: the spec's own, and one whose learning rate makes training diverge (NaN loss).
    args = ["search", str(SPEC), "-p", "smoke", "--runs-dir", str(dataset), "--no-deletion", "--study", "crash",
            "-o", "search.groups={}", "-o", "search.context=[true]", "-o", "search.history=[]", "-o", "search.max_level=2",
            "-o", "search.alternatives={lr: {spec: {}, diverge: {overrides: {training.lr: 1.0e+30}}}}"]  # fmt: skip
    result = CliRunner().invoke(app, [*args, "--n-trials", "2"])
    assert result.exit_code == 0, result.output
    trials = load_study_named(dataset, "crash", args)
    assert [t.state for t in trials] == [TrialState.COMPLETE, TrialState.FAIL]
    assert trials[1].params == {"alt.lr": "diverge"} and "training diverged" in trials[1].user_attrs["error"]
    assert "trial 1 FAIL: UsageError: training diverged" in result.output and "1 fail" in result.output


def load_study_named(runs: Path, name: str, args: list[str]) -> list[optuna.trial.FrozenTrial]:
    overrides = [args[i + 1] for i, a in enumerate(args) if a == "-o"]
    spec = load_spec(SPEC, "smoke", overrides)
    url = f"sqlite:///{search_dir(spec, runs) / 'study.db'}"
    return optuna.load_study(study_name=name, storage=url).get_trials()


def test_a_killed_worker_loses_nothing_and_its_trial_is_retried(dataset: Path, tmp_path: Path) -> None:
    runs = copy_dataset(dataset, tmp_path / "runs")
    overrides = ["search.groups={}", "search.history=[]", "search.heartbeat_s=1", "search.grace_s=2",
                 "search.training={batches_per_epoch: 1000}"]  # fmt: skip
    command = worker_command(
        runs, "--study", "killed", "--n-trials", "2", *[x for o in overrides for x in ("-o", o)]
    )
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    spec = load_spec(SPEC, "smoke", [*overrides, "search.max_level=2"])
    url = f"sqlite:///{search_dir(spec, runs) / 'study.db'}"
    victim = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    try:
        # Kill it while it trains its first trial: once the trial has its candidate (the train key is set
        # just before training, which takes seconds at this budget).
        deadline = time.monotonic() + 180
        training: list[optuna.trial.FrozenTrial] = []
        storage = None
        while not training and time.monotonic() < deadline and victim.poll() is None:
            time.sleep(0.1)
            if storage is None and Path(url.removeprefix("sqlite:///")).is_file():
                # The worker may be creating the tables right now: open as a worker does, with its retries.
                storage = open_storage(url, spec.search)
            if storage is not None and "killed" in optuna.get_all_study_names(storage):
                running = optuna.load_study(study_name="killed", storage=storage).get_trials(
                    states=(TrialState.RUNNING,)
                )
                training = [t for t in running if "train_key" in t.user_attrs]
        assert training, "the first worker never started training a trial"
        victim.send_signal(signal.SIGKILL)
    finally:
        victim.kill()
        victim.wait()
    killed = optuna.load_study(study_name="killed", storage=url).trials[training[0].number]
    assert killed.state == TrialState.RUNNING and killed.params == training[0].params
    rescuer = subprocess.run(command, capture_output=True, text=True, env=env, timeout=600)
    assert rescuer.returncode == 0, rescuer.stdout + rescuer.stderr
    trials = optuna.load_study(study_name="killed", storage=url).get_trials()
    assert trials[killed.number].state == TrialState.FAIL  # failed by the rescuer after the grace period
    retries = [t for t in trials if t.system_attrs.get("failed_trial") == killed.number]
    assert (
        len(retries) == 1 and retries[0].state == TrialState.COMPLETE and retries[0].params == killed.params
    )
    assert len(counted(trials)) == 2 and all(t.state == TrialState.COMPLETE for t in counted(trials))
