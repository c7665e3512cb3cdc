"""Where episodes are simulated: in this process, or fanned out over local worker processes.

An `Executor` takes a picklable `CollectionJob` and episode tasks and yields `EpisodeResult`s as
they complete, in any order; only the caller writes them to the dataset. A cluster executor (Ray,
Dask) implements the same interface: ship the job once per worker, run `EpisodeRunner.run`.
"""

from __future__ import annotations

import abc
import ast
import multiprocessing
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from abstractor import registry as reg
from abstractor.data.episodes import CollectionError, EpisodeResult, EpisodeRunner
from abstractor.spec.models import AbstractionSpec

EpisodeTask = tuple[int, str]
"""(episode id, regime)."""


@dataclass(frozen=True)
class CollectionJob:
    """Everything a worker needs, picklable.

    Attributes:
        spec_json: The resolved spec as JSON.
        plugins: (kind, name, class, params model) of the backend and the excitation. Classes pickle
            by reference, so a worker imports their modules; plugins registered at run time (in a
            test, a notebook) are registered again in the worker under the same name.
        max_attempts: Attempts per episode before collection fails.
    """

    spec_json: str
    plugins: tuple[tuple[str, str, Any, type[BaseModel]], ...]
    max_attempts: int

    @classmethod
    def of(cls, spec: AbstractionSpec, max_attempts: int) -> CollectionJob:
        """The job collecting `spec`, with its plugins looked up in this process's registry."""
        assert spec.collection is not None
        plugins = []
        for kind, section in (("backend", spec.backend), ("excitation", spec.collection.excitation)):
            info = reg.registry(kind).get(section.plugin)
            plugins.append((kind, info.name, info.obj, info.params))
        return cls(spec.model_dump_json(), tuple(plugins), max_attempts)

    def runner(self) -> EpisodeRunner:
        """Register the job's plugins where missing and build an `EpisodeRunner`."""
        for kind, name, obj, params in self.plugins:
            registry = reg.registry(kind)
            if name not in registry:
                registry.add(name, obj, params=params)
        return EpisodeRunner(AbstractionSpec.model_validate_json(self.spec_json), self.max_attempts)


class Executor(abc.ABC):
    """Runs episode tasks of one job and yields their results as they complete."""

    @abc.abstractmethod
    def run(self, job: CollectionJob, tasks: Sequence[EpisodeTask]) -> Iterator[EpisodeResult]:
        """Yield one `EpisodeResult` per task, in completion order.

        Raises:
            Whatever a task raised (`CollectionError`, `UsageError`, a plugin's bug), after the
            results that completed before it.
        """


class SerialExecutor(Executor):
    """Simulates the episodes one after the other in this process."""

    def run(self, job: CollectionJob, tasks: Sequence[EpisodeTask]) -> Iterator[EpisodeResult]:
        runner = job.runner()
        for episode_id, regime in tasks:
            yield runner.run(episode_id, regime)


_worker_runner: EpisodeRunner | None = None


def _init_worker(job: CollectionJob, collector: int | None = None) -> None:
    """Set up a worker of the collecting process `collector` (default: this worker's parent)."""
    global _worker_runner
    # Ctrl-C is the parent's to handle: it stops submitting and lets running episodes finish.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    watched = os.getppid() if collector is None else collector
    threading.Thread(target=_exit_with_parent, args=(watched,), daemon=True).start()
    reg.skip_entry_points()  # the job brings its backend and excitation: import those, not every plugin
    _worker_runner = job.runner()


def _exit_with_parent(collector: int) -> None:
    """End this worker when the collecting process dies (``kill -9``): nothing else would. A forked
    worker's parent is the fork server, which lives as long as any worker does, so the collecting
    process is watched by its pid, not through ``getppid``."""
    while _alive(collector):
        time.sleep(0.5)
    os._exit(1)


def _alive(pid: int) -> bool:
    """Whether process `pid` runs (a zombie, dead but not yet reaped, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True  # no /proc (macOS): the signal test is all there is
    return state not in ("Z", "X")


def _run_in_worker(task: EpisodeTask) -> EpisodeResult:
    assert _worker_runner is not None, "worker was not initialised"
    return _worker_runner.run(*task)


class ProcessExecutor(Executor):
    """Fans episodes out over local processes; each builds its own backend once.

    With "forkserver" (the default) one server process imports the job's backend and excitation
    modules (and the script, as a spawned worker would) once, and every worker is forked from it, so a
    worker starts without its own second of imports: on 2 cores that CPU is the workers' (about 5 % of
    a short collection). The server lives as long as this process and keeps the modules it imported
    first; "spawn" starts every worker from scratch.

    Args:
        workers: Number of processes.
        start_method: "forkserver" or "spawn" (never "fork": simulators and threads do not survive it).
        in_flight: Tasks queued per worker; bounds the results held in memory.
    """

    def __init__(self, workers: int, start_method: str = "forkserver", in_flight: int = 2) -> None:
        self.workers = workers
        self.start_method = start_method
        self.in_flight = in_flight

    def run(self, job: CollectionJob, tasks: Sequence[EpisodeTask]) -> Iterator[EpisodeResult]:
        problem = spawn_guard_problem()
        if problem is not None:
            raise CollectionError(problem)
        context = multiprocessing.get_context(self.start_method)
        if self.start_method == "forkserver":  # takes effect when this process's server first starts
            modules = {obj.__module__ for _, _, obj, _ in job.plugins} - {"__main__", "__mp_main__"}
            context.set_forkserver_preload(["__main__", __name__, *sorted(modules)])
        pending = list(reversed(tasks))
        running: set[Future[EpisodeResult]] = set()
        with ProcessPoolExecutor(
            self.workers, mp_context=context, initializer=_init_worker, initargs=(job, os.getpid())
        ) as pool:
            try:
                while pending or running:
                    while pending and len(running) < self.workers * self.in_flight:
                        running.add(pool.submit(_run_in_worker, pending.pop()))
                    done, running = wait(running, return_when=FIRST_COMPLETED)
                    for future in done:
                        try:
                            result = future.result()
                        except BrokenProcessPool as exc:
                            raise CollectionError(
                                f"a collector process died ({exc}); rerun to resume, or use --workers 1 "
                                f"to see the failure in this process ({GUARD_HINT})"
                            ) from None
                        yield result
            finally:
                pool.shutdown(wait=True, cancel_futures=True)


GUARD_HINT = (
    'a script that starts worker processes must run its pipeline calls under `if __name__ == "__main__":` '
    "(worker processes, and the fork server collection workers start from, import the script again)"
)
"""What the error says when a worker process cannot start."""


def spawn_guard_problem() -> str | None:
    """A sentence when the running script (``__main__``, a ``.py`` file) has no top-level
    ``if __name__ == "__main__":`` block, so that spawned workers would run it again; else None.

    The CLI (console script or ``python -m abstractor``: multiprocessing never re-runs a package's
    ``__main__``), modules run with ``-m`` that have the block, notebooks and ``python -c`` pass.
    """
    main = sys.modules.get("__main__")
    name = getattr(getattr(main, "__spec__", None), "name", None) or ""
    if name.endswith("__main__"):  # `python -m package`: spawn does not run a package's __main__ again
        return None
    path = getattr(main, "__file__", None)
    if not path or not str(path).endswith(".py") or not os.path.isfile(path):
        return None
    try:
        tree = ast.parse(Path(path).read_text())
    except (OSError, SyntaxError, UnicodeDecodeError):
        return None
    for node in tree.body:
        if isinstance(node, ast.If) and isinstance(node.test, ast.Compare) and len(node.test.ops) == 1:
            sides = [node.test.left, *node.test.comparators]
            names = {s.id for s in sides if isinstance(s, ast.Name)}
            values = {s.value for s in sides if isinstance(s, ast.Constant)}
            if isinstance(node.test.ops[0], ast.Eq) and names == {"__name__"} and values == {"__main__"}:
                return None
    return f'{path} has no `if __name__ == "__main__":` block: {GUARD_HINT}'


def local_executor(workers: int) -> Executor:
    """`SerialExecutor` for one worker, else a `ProcessExecutor`."""
    return SerialExecutor() if workers <= 1 else ProcessExecutor(workers)
