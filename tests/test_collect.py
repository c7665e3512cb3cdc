"""The collection stage on the toy cart: dataset layout, determinism, splits, resume, refusals."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
import pytest
import zarr
from pydantic import BaseModel
from typer.testing import CliRunner

from abstractor import registry as reg
from abstractor.cli.main import app
from abstractor.contracts.backend import Simulation, StepInfo
from abstractor.data import (
    FORMAT,
    CollectionError,
    CollectionProgress,
    collect,
    collection_key,
    dataset_path,
    episode_plan,
    episode_seed,
    open_dataset,
)
from abstractor.data.episodes import val_ranks
from abstractor.errors import UsageError
from abstractor.runs import spec_hash, stage_key
from abstractor.spec import AbstractionSpec, load_spec
from tests.conftest import ROOT, SPECS
from tests.fixtures.toy_plugins import CartBackend, CartParams, CartRegime, CartSim

TOY = SPECS / "good" / "toy.yaml"


def toy(*overrides: str, profile: str | None = "smoke") -> AbstractionSpec:
    return load_spec(TOY, profile, list(overrides))


def tree(path: Path) -> dict[str, bytes]:
    """Every file under `path` by relative name, with its bytes."""
    return {str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()}


def invoke(*args: str) -> tuple[int, str]:
    result = CliRunner().invoke(app, list(args))
    return result.exit_code, result.output


# -- test backends: a slow cart (to interrupt) and a flaky one (unstable, NaN, terminating) ----------


class SlowCart(CartBackend):
    """The toy cart, 0.1 s slower to build per episode."""

    def make(self, regime: BaseModel, seed: int, sample_dt: float) -> Simulation:
        time.sleep(0.1)
        return super().make(regime, seed, sample_dt)


class FlakyRegime(CartRegime):
    mode: Literal["none", "unstable", "nan", "always", "terminate"] = "none"


class FlakySim(CartSim):
    """Unstable at step 55 or NaN in cart.v from step 52 when `fails`; or terminated at step 60."""

    def __init__(self, mode: str, fails: bool, mass: float, regime: CartRegime, seed: int, dt: float) -> None:
        super().__init__(mass, regime.damping, regime.noise, seed, dt)
        self.mode, self.fails, self.steps = mode, fails, 0

    def step(self, command: np.ndarray) -> StepInfo:
        self.steps += 1
        info = super().step(command)
        if self.fails and self.mode != "nan" and self.steps == 55:
            return StepInfo(unstable=True, reason="test blow-up")
        if self.mode == "terminate" and self.steps == 60:
            return StepInfo(terminated=True, reason="end stop")
        return info

    def read(self) -> np.ndarray:
        values = super().read()
        if self.fails and self.mode == "nan" and self.steps >= 52:
            values[1] = np.nan
        return values


class FlakyCart(CartBackend):
    """Unstable or NaN for a third of the seeds, always unstable, or terminating after 10 samples."""

    regime_params = FlakyRegime

    def make(self, regime: BaseModel, seed: int, sample_dt: float) -> Simulation:
        assert isinstance(regime, FlakyRegime) and isinstance(self.params, CartParams)
        fails = regime.mode == "always" or (regime.mode in ("unstable", "nan") and seed % 3 == 0)
        return FlakySim(regime.mode, fails, self.params.mass, regime, seed, sample_dt)


@pytest.fixture
def test_backends() -> Iterator[None]:
    reg.backends.add("toy.slow_cart", SlowCart, params=CartParams)
    reg.backends.add("toy.flaky_cart", FlakyCart, params=CartParams)
    yield
    reg.backends.remove("toy.slow_cart")
    reg.backends.remove("toy.flaky_cart")


# -- keys, plan, seeds, splits ---------------------------------------------------------------------


def test_collection_key_depends_on_collection_sections_only() -> None:
    base = collection_key(toy())
    assert len(base) == 16 and base == collection_key(toy())
    same = ["training.epochs=7", "regimes.rough.context.surface=slick", "collection.workers=7", "model=null"]
    for override in same:
        assert collection_key(toy(override)) == base, override
    other = [
        "sample_dt=0.01",
        "regimes.rough.backend.damping=2.0",
        "collection.seed=1",
        "backend.params.mass=3.0",
    ]
    for override in other:
        assert collection_key(toy(override)) != base, override
    assert spec_hash(toy("training.epochs=7")) != spec_hash(toy())
    # Canonical JSON: the order of mapping keys does not matter.
    spec = toy()
    data = spec.model_dump(mode="json")
    data["regimes"] = dict(reversed(list(data["regimes"].items())))
    reordered = AbstractionSpec.model_validate_json(json.dumps(data))
    sections = ("regimes", "collection")
    assert stage_key(reordered, sections) == stage_key(spec, sections)


def test_plan_seeds_and_splits() -> None:
    spec = toy("collection.episodes={smooth: 10, rough: 5}", "collection.val_ratio=0.2")
    assert spec.collection is not None
    plan = episode_plan(spec.collection)
    assert [p.id for p in plan] == list(range(15)) and plan == episode_plan(spec.collection)
    assert [p.regime for p in plan] == ["rough"] * 5 + ["smooth"] * 10  # sorted regime names
    val = [p for p in plan if p.split == "val"]
    assert {(r, sum(p.regime == r for p in val)) for r in ("rough", "smooth")} == {
        ("rough", 1),
        ("smooth", 2),
    }
    assert (
        val_ranks(1, 0.5) == frozenset() and len(val_ranks(2, 0.01)) == 1 and len(val_ranks(100, 0.2)) == 20
    )
    seeds = {episode_seed(0, i, a) for i in range(50) for a in range(3)}
    assert len(seeds) == 150 and all(0 <= s < 2**63 for s in seeds)
    assert episode_seed(-1, 3, 0) == episode_seed(-1, 3, 0) != episode_seed(1, 3, 0)


# -- the dataset ------------------------------------------------------------------------------------


def test_dataset_is_self_describing(tmp_path: Path) -> None:
    spec = toy("collection.episodes={smooth: 4, rough: 2, icy: 1}")
    report = collect(spec, tmp_path, workers=1)
    assert report.path == tmp_path / "toy" / f"data-{collection_key(spec)}" / "dataset.zarr"
    assert report.episodes == {"icy": 1, "rough": 2, "smooth": 4} and not report.up_to_date
    assert report.transitions == {"icy": 49, "rough": 98, "smooth": 196}  # 2 s - 1 s warm-up at 0.02 s
    root = zarr.open_group(report.path, mode="r")
    attrs: dict[str, Any] = dict(root.attrs.asdict())
    assert (attrs["format"], attrs["format_version"], attrs["complete"]) == (FORMAT, 1, True)
    assert attrs["collection_key"] == report.key and attrs["spec_sha256"] == spec_hash(spec)
    assert attrs["spec"]["name"] == "toy" and attrs["backend"] == {
        "plugin": "toy.cart",
        "params": {"mass": 2.0},
        "version": "0",
    }
    assert [s["name"] for s in attrs["signals"]][:2] == ["cart.x", "cart.v"]
    assert attrs["signals"][2]["circular"] and attrs["signals"][4]["bounds"] == [-1.0, 1.0]
    assert attrs["commands"] == ["cmd.push", "cmd.twist"]
    icy = next(r for r in attrs["regimes"] if r["name"] == "icy")
    assert icy == {"name": "icy", "context": {"surface": "slick"}, "held_out": True, "episodes": 1}
    assert (attrs["sample_dt"], attrs["seed"], attrs["val_ratio"]) == (0.02, 0, 0.2)
    assert attrs["summary"]["transitions"] == 343
    assert not (report.path.parent / ".partial").exists()

    data = open_dataset(report.path)
    assert len(data) == 7 and data.regimes == ("icy", "rough", "smooth") and data.sample_dt == 0.02
    assert data.catalog.names == tuple(s["name"] for s in attrs["signals"])
    assert [r.split for r in data.select(regime="smooth")] == ["train", "train", "val", "train"]
    for record in data.episodes:
        signals, commands = data.episode(record.id)
        assert signals.shape == (50, 6) and commands.shape == (50, 2) and signals.dtype == np.float64
        assert record.seed == episode_seed(0, record.id, 0) and record.family == "steps"
        # The toy backend reads its commands back: sample t+1 shows the command applied at t.
        np.testing.assert_array_equal(signals[1:, 4:], commands[:-1])
    stored = root["episodes/000003/signals"]
    assert isinstance(stored, zarr.Array) and stored.chunks == (50, 6)
    assert root["episodes/000003"].attrs["regime"] == "smooth"
    window = data.arrays(3)[0][10:20]
    np.testing.assert_array_equal(window, data.episode(3, 10, 20)[0])


def test_byte_identical_and_worker_independent(tmp_path: Path) -> None:
    spec = toy("collection.episodes={smooth: 3, rough: 2}")
    first = collect(spec, tmp_path / "a", workers=1)
    second = collect(spec, tmp_path / "b", workers=1)
    code, output = invoke(
        "collect", str(TOY), "-p", "smoke", "-o", "collection.episodes={smooth: 3, rough: 2}",
        "--runs-dir", str(tmp_path / "c"), "--workers", "2",
    )  # fmt: skip
    assert code == 0, output
    assert "collected 5 episode(s)" in output and "total" in output
    third = tmp_path / "c" / first.path.relative_to(tmp_path / "a")
    assert tree(first.path) == tree(second.path) == tree(third)
    assert len(tree(first.path)) > 20


def test_complete_dataset_is_up_to_date(tmp_path: Path) -> None:
    spec = toy()
    report = collect(spec, tmp_path, workers=1)
    before = {p: p.stat().st_mtime_ns for p in report.path.rglob("*")}
    code, output = invoke("collect", str(TOY), "-p", "smoke", "--runs-dir", str(tmp_path))
    assert code == 0 and "up to date" in output
    assert {p: p.stat().st_mtime_ns for p in report.path.rglob("*")} == before


# -- resume -----------------------------------------------------------------------------------------

KILLED_RUN = """
import sys
sys.path.insert(0, {root!r})
from abstractor import registry as reg
from abstractor.data import collect
from abstractor.spec import load_spec
from tests.fixtures.toy_plugins import CartParams
from tests.test_collect import SlowCart
reg.backends.add("toy.slow_cart", SlowCart, params=CartParams)
collect(load_spec({spec!r}, "smoke", {overrides!r}), {runs!r}, workers={workers})
"""


def descendants(pid: int) -> set[int]:
    """The live processes below `pid` (from /proc)."""
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        children.setdefault(int(fields[1]), []).append(int(stat.parent.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            found.add(child)
            todo.append(child)
    return found


@pytest.mark.usefixtures("test_backends")
def test_resume_after_kill_9(tmp_path: Path) -> None:
    overrides = ["backend.plugin=toy.slow_cart", "collection.episodes={smooth: 6, rough: 4}"]
    spec = toy(*overrides)
    path = dataset_path(spec, tmp_path / "killed")
    script = KILLED_RUN.format(
        root=str(ROOT), spec=str(TOY), overrides=overrides, runs=str(tmp_path / "killed"), workers=1
    )
    process = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT)
    try:
        deadline = time.monotonic() + 180
        episodes = path / "episodes"
        while time.monotonic() < deadline and process.poll() is None:
            if episodes.is_dir() and len(list(episodes.iterdir())) >= 3:  # zarr.json + 2 episodes
                break
            time.sleep(0.005)
        reached = episodes.is_dir() and len(list(episodes.iterdir())) >= 3
        os.kill(process.pid, signal.SIGKILL)
    finally:
        process.wait()
    assert reached, "the collection never wrote two episodes"
    assert process.returncode == -signal.SIGKILL
    left = sorted(p.name for p in (path / "episodes").iterdir() if p.name != "zarr.json")
    assert 2 <= len(left) < 10 and not zarr.open_group(path, mode="r").attrs["complete"]
    with pytest.raises(UsageError, match="incomplete"):
        open_dataset(path)
    fake = path.parent / ".partial" / "000009"  # a leftover half-written episode
    fake.mkdir(parents=True, exist_ok=True)
    (fake / "zarr.json").write_text("{ truncated")
    progress: list[int] = []
    report = collect(spec, tmp_path / "killed", progress=lambda state: progress.append(state.done))
    assert report.collected == 10 - len(left) and progress[0] == len(left) and progress[-1] == 10
    clean = collect(spec, tmp_path / "clean", workers=1)
    assert tree(report.path) == tree(clean.path)


@pytest.mark.usefixtures("test_backends")
def test_the_workers_of_a_killed_collection_end_with_it(tmp_path: Path) -> None:
    overrides = ["backend.plugin=toy.slow_cart", "collection.episodes={smooth: 6, rough: 4}"]
    path = dataset_path(toy(*overrides), tmp_path)
    script = KILLED_RUN.format(
        root=str(ROOT), spec=str(TOY), overrides=overrides, runs=str(tmp_path), workers=2
    )
    process = subprocess.Popen([sys.executable, "-c", script], cwd=ROOT)
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and process.poll() is None:
            if (path / "episodes").is_dir() and len(list((path / "episodes").iterdir())) >= 2:
                break
            time.sleep(0.005)
        workers = descendants(process.pid)  # the forkserver and the two workers forked from it
        os.kill(process.pid, signal.SIGKILL)
    finally:
        process.wait()
    assert len(workers) >= 2
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and any(Path(f"/proc/{pid}").exists() for pid in workers):
        time.sleep(0.1)
    assert not [pid for pid in workers if Path(f"/proc/{pid}").exists()], "workers outlived the collection"


def test_resume_after_interrupt_with_workers(tmp_path: Path) -> None:
    spec = toy("collection.episodes={smooth: 4, rough: 2}")

    def interrupt(state: CollectionProgress) -> None:
        if state.done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect(spec, tmp_path / "a", workers=2, progress=interrupt)
    report = collect(spec, tmp_path / "a", workers=2)
    assert report.collected == 4
    assert tree(report.path) == tree(collect(spec, tmp_path / "b", workers=1).path)


# -- discarded and terminated episodes --------------------------------------------------------------


@pytest.mark.usefixtures("test_backends")
@pytest.mark.parametrize(
    ("mode", "reason"), [("unstable", "unstable (test blow-up)"), ("nan", "non-finite cart.v")]
)
def test_unstable_episodes_are_discarded_and_counted(tmp_path: Path, mode: str, reason: str) -> None:
    spec = toy(
        "backend.plugin=toy.flaky_cart",
        "collection.episodes={smooth: 6, rough: 6}",
        f"regimes.rough.backend.mode={mode}",
    )
    report = collect(spec, tmp_path, workers=1)
    data = open_dataset(report.path)
    rough = data.select(regime="rough")
    assert report.discarded["smooth"] == {} and report.discarded["rough"] == {
        reason: sum(r.attempt for r in rough)
    }
    assert sum(r.attempt for r in rough) > 0 and all(r.seed % 3 != 0 for r in rough)
    assert all(r.length == 50 for r in data.episodes)
    code, output = invoke(
        "collect", str(TOY), "-p", "smoke", "--runs-dir", str(tmp_path), "-o", "backend.plugin=toy.flaky_cart",
        "-o", "collection.episodes={smooth: 6, rough: 6}", "-o", f"regimes.rough.backend.mode={mode}",
    )  # fmt: skip
    assert code == 0 and "up to date" in output


@pytest.mark.usefixtures("test_backends")
def test_always_unstable_fails_clearly(tmp_path: Path) -> None:
    spec = toy("backend.plugin=toy.flaky_cart", "regimes.rough.backend.mode=always")
    with pytest.raises(
        CollectionError, match=r"episode 0 \(regime 'rough'\) was discarded in all 5 attempts"
    ):
        collect(spec, tmp_path, workers=1)
    code, output = invoke(
        "collect", str(TOY), "-p", "smoke", "--runs-dir", str(tmp_path), "-o", "backend.plugin=toy.flaky_cart",
        "-o", "regimes.rough.backend.mode=always", "--workers", "1",
    )  # fmt: skip
    assert code == 1 and output.startswith("error: episode 0") and "Traceback" not in output


@pytest.mark.usefixtures("test_backends")
def test_too_many_discarded_attempts_stop_collection_and_a_larger_cap_resumes(tmp_path: Path) -> None:
    flaky = ["backend.plugin=toy.flaky_cart", "collection.episodes={smooth: 2, rough: 8}"]
    flaky.append("regimes.rough.backend.mode=unstable")
    reference = collect(toy(*flaky, "collection.max_discarded=4"), tmp_path / "reference", workers=1)
    assert reference.discarded["rough"] == {"unstable (test blow-up)": 4}
    spec = toy(*flaky, "collection.max_discarded=0.15")  # at most 2 (0.15 of 10, rounded up)
    with pytest.raises(CollectionError) as failure:
        collect(spec, tmp_path / "runs", workers=1)
    assert str(failure.value) == (
        "3 attempts were discarded, more than collection.max_discarded allows (2: 0.15 of 10 planned "
        "episodes), most often 'unstable (test blow-up)' (3, in regime 'rough'); fix the backend or the "
        "excitation, or raise collection.max_discarded and rerun to resume"
    )
    args = ["collect", str(TOY), "-p", "smoke", "--runs-dir", str(tmp_path / "runs"), "--workers", "1"]
    for override in [*flaky, "collection.max_discarded=0.15"]:
        args += ["-o", override]
    code, output = invoke(*args)
    assert code == 1 and output.startswith("error: 3 attempts were discarded") and output.count("\n") == 1
    # The episodes written before the stop are whole: a larger cap (not part of the key) resumes them.
    stopped = dataset_path(spec, tmp_path / "runs")
    assert not json.loads((stopped / "zarr.json").read_text())["attributes"]["complete"]
    resumed = collect(toy(*flaky, "collection.max_discarded=0.5"), tmp_path / "runs", workers=1)
    assert resumed.path == stopped and 0 < resumed.collected < 12
    same = lambda path: {k: v for k, v in tree(path).items() if k != "zarr.json"}  # noqa: E731
    assert same(resumed.path) == same(reference.path)
    assert open_dataset(resumed.path).attrs["summary"] == open_dataset(reference.path).attrs["summary"]


@pytest.mark.usefixtures("test_backends")
def test_terminated_episodes_keep_their_samples(tmp_path: Path) -> None:
    spec = toy("backend.plugin=toy.flaky_cart", "regimes.smooth.backend.mode=terminate")
    data = open_dataset(collect(spec, tmp_path, workers=1).path)
    smooth, rough = data.select(regime="smooth"), data.select(regime="rough")
    assert all(r.terminated and r.length == 11 for r in smooth)  # 50 warm-up steps, then 10 steps
    assert all(not r.terminated and r.length == 50 for r in rough)


def test_too_short_maneuver_is_a_usage_error(tmp_path: Path) -> None:
    code, output = invoke(
        "collect", str(TOY), "-p", "smoke", "--runs-dir", str(tmp_path), "-o", "collection.warmup_s=2.0"
    )
    assert code == 2 and "too short for 100 warm-up steps" in output and "Traceback" not in output


# -- refusals ---------------------------------------------------------------------------------------


def _interrupted(spec: AbstractionSpec, runs: Path) -> Path:
    def interrupt(state: CollectionProgress) -> None:
        if state.done == 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        collect(spec, runs, workers=1, progress=interrupt)
    return dataset_path(spec, runs)


def _foreign(path: Path) -> None:
    path.mkdir(parents=True)
    (path / "notes.txt").write_text("my data")


def _plain_zarr(path: Path) -> None:
    zarr.create_group(path, attributes={"format": "something.else"})


def _garbage_metadata(path: Path) -> None:
    path.mkdir(parents=True)
    (path / "zarr.json").write_text("{ not json")


def _wrong_shape(path: Path) -> None:
    episode = zarr.open_group(path / "episodes" / "000001", mode="a")
    episode.create_array("signals", shape=(7, 3), dtype="float64", overwrite=True)


def _other_spec(path: Path) -> None:
    other = collect(toy("collection.seed=5"), path.parents[3] / "other", workers=1)
    path.parent.mkdir(parents=True)
    other.path.rename(path)


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (_foreign, "is not an abstractor dataset (its zarr metadata is unreadable"),
        (_plain_zarr, "is not an abstractor dataset (its root attributes lack format"),
        (_garbage_metadata, "is not an abstractor dataset"),
        (_wrong_shape, "is a corrupt dataset: episode 000001 has signals of shape (7, 3)"),
        (_other_spec, "was collected for another spec"),
    ],
)
def test_foreign_or_corrupt_directories_are_refused_untouched(
    tmp_path: Path, damage: Callable[[Path], None], message: str
) -> None:
    spec = toy()
    path = dataset_path(spec, tmp_path / "runs")
    if damage is _wrong_shape:
        _interrupted(spec, tmp_path / "runs")
    damage(path)
    before = tree(path)
    code, output = invoke("collect", str(TOY), "-p", "smoke", "--runs-dir", str(tmp_path / "runs"))
    assert code == 2, output
    assert output.startswith("error: ") and message in output and output.count("\n") == 1
    assert tree(path) == before
    with pytest.raises(UsageError):
        open_dataset(path, collection_key(spec))


# -- `abstractor render`: its errors name their cause -------------------------------------------------


def _mujoco_renderer(self: CartSim, width: int, height: int) -> np.ndarray:
    import mujoco

    # The cart's MJCF keeps MuJoCo's default 640 x 480 offscreen buffer: the Renderer refuses the frame.
    return np.asarray(mujoco.Renderer(self.model, height, width).render())


def _no_gl_context(self: CartSim, width: int, height: int) -> np.ndarray:
    raise RuntimeError("Cannot create an EGL context.")


FRAMEBUFFER_HINT = (
    'give the model a larger offscreen buffer, <visual><global offwidth="960" offheight="640"/>'
)
GL_HINT = "; headless rendering needs MUJOCO_GL=egl or osmesa"


@pytest.mark.parametrize(
    ("render", "cause", "hint"),
    [
        (_mujoco_renderer, "Image width 960 > framebuffer width 640", FRAMEBUFFER_HINT),
        (_no_gl_context, "Cannot create an EGL context.", GL_HINT),
        (None, "CartSim cannot render", None),
    ],
)
def test_render_errors_hint_only_at_their_cause(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, render: Any, cause: str, hint: str | None
) -> None:
    if render is not None:
        monkeypatch.setattr(CartSim, "render", render)
    code, output = invoke("render", str(TOY), "-p", "smoke", "--out", str(tmp_path), "--seconds", "0.1")
    assert code == 2 and output.startswith(f"error: rendering failed ({cause}") and output.count("\n") == 1
    for known in (FRAMEBUFFER_HINT, GL_HINT):
        assert (known in output) == (known == hint), output


def test_a_collection_worker_runs_episodes_without_loading_zarr(tmp_path: Path) -> None:
    # Only the collecting process writes datasets; a worker importing zarr pays 0.4 s for nothing. The
    # subprocess does what a spawned worker does: unpickle the job, initialise, run an episode.
    import pickle

    from abstractor.data.executor import CollectionJob

    job = tmp_path / "job.pickle"
    job.write_bytes(pickle.dumps(CollectionJob.of(load_spec(ROOT / "specs" / "hmmwv.yaml", "smoke"), 2)))
    code = (
        "import pickle, sys\n"
        "job = pickle.loads(open(sys.argv[1], 'rb').read())\n"
        "from abstractor.data.executor import _init_worker, _run_in_worker\n"
        "_init_worker(job)\n"
        "assert len(_run_in_worker((0, 'flat')).signals) > 2\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] == 'zarr')[:3])\n"
    )
    out = subprocess.run([sys.executable, "-c", code, str(job)], capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"
