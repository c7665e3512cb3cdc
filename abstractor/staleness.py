"""Which stage directories of a runs directory are current and which are stale: the logic of
`abstractor runs` (nothing here prints; `abstractor.inventory` finds the stage directories).

A stage directory is *current* for some spec files when a stage key of one of their profiles (the default
one and every one the file declares) points to it, directly or through what a current directory names
(`current_dirs`); `stale_dirs` is what `abstractor runs clean` removes: the other stage directories of
those specs' names, never ``recordings/``, never another spec name's folder, never an entry that is not
a stage directory (a transfer's temporary ``transfer-<key>.tmp-<pid>``, ``locks/``).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from abstractor.errors import UsageError
from abstractor.inventory import RECORDINGS, Say, StageDir, _read_json, parse_stage
from abstractor.spec import AbstractionSpec, SpecError, validate_all_profiles

if TYPE_CHECKING:
    from abstractor.search.space import SpecSource

SEARCH_ENUMERATE_LIMIT = 256
"""Largest search space whose candidates `current_dirs` compiles; a larger one keeps every model,
policy, transfer, report and probe directory of its spec name."""


@dataclass
class Current:
    """The stage directories that current stage keys of some spec files point to.

    Attributes:
        names: The spec names covered: only their folders are judged.
        dirs: (spec name, directory name) -> why it is current (the first reason found).
        uncertain: spec name -> stage -> why every directory of that stage is kept (what is current
            could not be told).
    """

    names: set[str] = field(default_factory=set)
    dirs: dict[tuple[str, str], str] = field(default_factory=dict)
    uncertain: dict[str, dict[str, str]] = field(default_factory=dict)

    def add(self, path: Path, why: str) -> bool:
        """Mark ``<runs>/<name>/<dir>`` current; True when it was not yet."""
        entry = (path.parent.name, path.name)
        if entry in self.dirs:
            return False
        self.dirs[entry] = why
        return True

    def keep_stages(self, name: str, stages: Sequence[str], why: str) -> None:
        """Keep every directory of `stages` of spec name `name`."""
        for stage in stages:
            self.uncertain.setdefault(name, {}).setdefault(stage, why)

    def why(self, stage_dir: StageDir) -> str | None:
        """Why `stage_dir` is kept, or None when it is stale (or of a name not covered)."""
        if stage_dir.spec not in self.names:
            return None
        if stage_dir.stage == RECORDINGS:
            return "recordings are always kept"
        found = self.dirs.get((stage_dir.spec, stage_dir.path.name))
        return found or self.uncertain.get(stage_dir.spec, {}).get(stage_dir.stage)

    def mark(self, dirs: Sequence[StageDir]) -> list[StageDir]:
        """`dirs` with `current` and `why` filled in (None for names not covered)."""
        for d in dirs:
            d.why = self.why(d)
            d.current = None if d.spec not in self.names else (d.why is not None)
        return list(dirs)


def load_profiles(path: Path) -> dict[str | None, AbstractionSpec]:
    """The resolved spec of the default profile (None) and of every profile the file declares.

    Raises:
        UsageError: the spec does not load (with its first issue).
    """
    try:
        return validate_all_profiles(path)
    except SpecError as exc:
        first = exc.issues[0] if exc.issues else "unknown issue"
        more = f" (and {len(exc.issues) - 1} more issues)" if len(exc.issues) > 1 else ""
        raise UsageError(f"spec {path} does not load: {first}{more}") from None


def current_dirs(spec_files: Sequence[Path], runs_dir: str | Path, say: Say | None = None) -> Current:
    """The stage directories current for `spec_files` under `runs_dir`.

    For the default profile and every declared profile of each file: the directories of
    `abstractor.pipeline.stage_dirs`, both refinements (`refine_dir`, control or not), the probe and the
    search directory; every stage directory a path in a current refinement's ``refine.json``,
    ``round-*/round.json`` or ``round-*/policy/done.json`` lies in, and the transfer of each round's policy;
    for a current search directory, the stages of every candidate of its space (compiled with and
    without the search's training budget, one per level-3 learner seed; a space larger than
    `SEARCH_ENUMERATE_LIMIT` keeps every model, policy, transfer, report and probe directory). Then, until
    nothing is added, the directories a current policy's ``done.json`` names; last, the probe of every
    current NRD and the report of every current transfer (they share the key).

    Raises:
        UsageError: a spec does not load or its keys cannot be computed.
    """
    from abstractor.pipeline import stage_dirs
    from abstractor.probe import probe_dir
    from abstractor.refine import refine_dir
    from abstractor.search.run import search_dir
    from abstractor.search.space import SpecSource

    runs = Path(runs_dir)
    say = say or (lambda _: None)
    current = Current()
    loaded = [(Path(file), load_profiles(Path(file))) for file in spec_files]  # all load before any key
    for file, profiles in loaded:
        for profile, spec in profiles.items():
            label = f"{file}" + (f" -p {profile}" if profile else "")
            say(f"stage keys of {label}")
            current.names.add(spec.name)
            for stage, path in stage_dirs(spec, runs).items():
                current.add(path, f"{label}: {stage}")
            current.add(probe_dir(spec, runs), f"{label}: probe")
            for control in (False, True):
                refine = refine_dir(spec, runs, control)
                current.add(refine, f"{label}: refine" + (" --control" if control else ""))
                _refine_refs(current, spec, runs, refine, label)
            search = search_dir(spec, runs)
            current.add(search, f"{label}: search")
            if search.is_dir() and spec.search is not None:
                say(f"search candidates of {label}")
                _search_candidates(current, SpecSource(file, profile), spec, runs, label)
    _follow_policies(current, runs)
    for (name, directory), why in list(current.dirs.items()):
        parsed = parse_stage(directory)
        if parsed and parsed[0] in ("nrd", "transfer"):
            partner = "probe" if parsed[0] == "nrd" else "report"
            current.add(runs / name / f"{partner}-{parsed[1]}", f"{why} ({partner} of {directory})")
    return current


def stale_dirs(dirs: Sequence[StageDir], current: Current, older_than_s: float = 0.0) -> list[StageDir]:
    """The directories of `dirs` of a covered spec name that nothing current points to (``recordings/``
    never), untouched for at least `older_than_s` seconds. Fills in `current` and `why` of `dirs`."""
    current.mark(dirs)
    return [d for d in dirs if d.current is False and d.age_s >= older_than_s]


def _named(data: Any) -> Iterator[tuple[str, str, tuple[str, ...]]]:
    """(spec name, stage directory, the rest of the path) of every path string in JSON `data` that goes
    through ``<name>/<stage>-<key>/`` (the last such part: where the runs directory lies is the user's,
    what a stage writes inside its directory is never named like a stage)."""
    if isinstance(data, Mapping):
        for value in data.values():
            yield from _named(value)
    elif isinstance(data, list):
        for value in data:
            yield from _named(value)
    elif isinstance(data, str) and "/" in data:
        parts = Path(data).parts
        for k in range(len(parts) - 1, 0, -1):
            if parse_stage(parts[k]) is not None:
                yield parts[k - 1], parts[k], parts[k + 1 :]
                return


def _keep_named(current: Current, data: Any, runs: Path, why: str) -> None:
    for name, directory, _ in _named(data):
        current.add(runs / name / directory, why)


def _relocated(recorded: str, runs: Path) -> Path:
    """A recorded path moved under `runs` (the runs directory may have moved since it was written)."""
    for name, directory, rest in _named(recorded):
        return runs.joinpath(name, directory, *rest)
    return Path(recorded)


def _refine_refs(current: Current, spec: AbstractionSpec, runs: Path, refine: Path, label: str) -> None:
    """What a current refinement directory names, and the transfer of each round's policy."""
    from abstractor.env.transfer import transfer_dir

    if not refine.is_dir():
        return
    why = f"{label}: named by {refine.name}"
    _keep_named(current, _read_json(refine / "refine.json"), runs, why)
    policies: dict[Path, bool] = {}  # policy -> named by a finished round
    for round_dir in sorted(p for p in refine.glob("round-*") if p.is_dir()):
        record = _read_json(round_dir / "round.json")
        _keep_named(current, record, runs, f"{why}/{round_dir.name}")
        _keep_named(current, _read_json(round_dir / "policy" / "done.json"), runs, f"{why}/{round_dir.name}")
        if isinstance(record, Mapping) and isinstance(record.get("policy"), str):
            policies[_relocated(record["policy"], runs)] = True
        policies.setdefault(round_dir / "policy", False)
    for policy, finished in policies.items():
        if (policy / "policy.pt").is_file():
            current.add(
                transfer_dir(spec, runs, policy), f"{label}: transfer of {refine.name}'s {policy.parent.name}"
            )
        elif finished:  # a finished round's policy is gone: its transfer cannot be told apart
            current.keep_stages(spec.name, ("transfer", "report"),
                                f"{label}: {policy} of a finished round is missing")  # fmt: skip


def _search_candidates(
    current: Current, source: SpecSource, spec: AbstractionSpec, runs: Path, label: str
) -> None:
    """The stage directories of every candidate of a current search's space."""
    from abstractor.pipeline import stage_dirs
    from abstractor.search.hierarchy import seeded
    from abstractor.search.space import SearchSpace, compile_candidate

    space = SearchSpace.of(spec)
    if space.size > SEARCH_ENUMERATE_LIMIT:
        current.keep_stages(spec.name, ("nrd", "policy", "transfer", "report", "probe"),
                            f"{label}: its search space ({space.size} candidates) is too large to enumerate")  # fmt: skip
        return
    names = [d.name for d in space.dimensions]
    for values in itertools.product(*(d.choices for d in space.dimensions)):
        params = dict(zip(names, values, strict=True))
        for budget in (True, False):
            try:
                candidate = compile_candidate(source, space, params, budget)
            except UsageError:  # not a valid spec: never trained
                continue
            for offset in range(max(1, space.search.level3_seeds)):
                try:
                    seeded_spec = seeded(candidate, offset)
                except UsageError:  # no learner seed: one policy only
                    break
                for stage, path in stage_dirs(seeded_spec, runs).items():
                    current.add(path, f"{label}: search candidate '{space.label(params)}' ({stage})")


def _follow_policies(current: Current, runs: Path) -> None:
    """Until nothing is added: the directories each current policy's ``done.json`` names."""
    done: set[tuple[str, str]] = set()
    while True:
        todo = [(entry, why) for entry, why in current.dirs.items()
                if entry not in done and (parse_stage(entry[1]) or ("",))[0] == "policy"]  # fmt: skip
        if not todo:
            return
        for (name, directory), why in todo:
            done.add((name, directory))
            record = _read_json(runs / name / directory / "done.json")
            _keep_named(current, record, runs, f"named by {directory}/done.json ({why})")
