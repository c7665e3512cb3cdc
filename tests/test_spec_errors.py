"""The malformed-spec corpus: each file exits 2 naming its file:line and field path."""

from __future__ import annotations

import math
import os
import re
import resource
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner

from abstractor.cli.main import app
from abstractor.spec import SpecError, reader
from abstractor.spec.check import validate_tree
from abstractor.spec.source import load_tree

BAD = Path(__file__).resolve().parent / "specs" / "bad"
CASES = sorted(BAD.glob("*.yaml"))
ADDRESS_SPACE = 1 << 30  # hostile specs are loaded in a process that may not map more than 1 GiB
HANG_GUARD_S = 300  # not a timing assertion: only stops a loader that never returns


@dataclass(frozen=True)
class Expected:
    """The error line a case must produce: `file[:line]: path: ... text ...`."""

    path: str
    text: str
    file_name: str
    line: int | None

    def found_in(self, stderr: str) -> bool:
        where = f":{self.line}" if self.line is not None else ""
        pattern = rf"^error: (?:.*/)?{re.escape(self.file_name)}{where}: {re.escape(self.path)}: .*"
        return any(re.match(pattern + re.escape(self.text), line) for line in stderr.splitlines())


def header(case: Path) -> dict[str, str]:
    """The case's leading `# key: value` comment lines."""
    out: dict[str, str] = {}
    for line in case.read_text(encoding="utf-8").splitlines():
        if not line.startswith("# ") or ":" not in line:
            break
        key, _, value = line[2:].partition(":")
        out[key.strip()] = value.strip()
    return out


def expectation(case: Path) -> Expected:
    """What the case expects, from its header and its `# <--` marker.

    `# expect: path | text` gives the field path and message; `# expect-file: other` names the file the
    error is reported in (relative to the case). A regular target file carries exactly one `# <--`
    marker on the reported line; a target that is not a regular file (a directory, a device) has no line.
    """
    head = header(case)
    path, text = (part.strip() for part in head["expect"].split("|"))
    target = case.parent / head["expect-file"] if "expect-file" in head else case
    line = None
    if target.is_file():
        text_lines = target.read_text(encoding="utf-8").splitlines()
        marked = [i + 1 for i, line in enumerate(text_lines) if line.rstrip().endswith("# <--")]
        assert len(marked) == 1, f"{target.name} needs exactly one '# <--' marker"
        line = marked[0]
    return Expected(path, text, target.name, line)


HOSTILE = [case for case in CASES if "hostile" in header(case)]
TAME = [case for case in CASES if case not in HOSTILE]


def test_corpus_is_large_enough() -> None:
    assert len(CASES) >= 25 and len(HOSTILE) >= 4


@pytest.mark.parametrize("case", TAME, ids=[case.stem for case in TAME])
def test_malformed_spec_exits_2_with_location(case: Path) -> None:
    expected = expectation(case)
    result = CliRunner().invoke(app, ["spec", "validate", str(case)])
    assert result.exit_code == 2, result.output
    assert expected.found_in(result.stderr), f"expected {expected} in:\n{result.stderr}"
    assert "Traceback" not in result.output


def _limit_address_space() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE, ADDRESS_SPACE))


def _hostile_cli(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess[str]:
    """The real CLI in a process limited to `ADDRESS_SPACE`, stopped by the hang guard if it never returns."""
    env = {**os.environ, "COLUMNS": "200", "OMP_NUM_THREADS": "1"}
    return subprocess.run(
        [sys.executable, "-m", "abstractor", *args],
        capture_output=True,
        text=True,
        env=env,
        cwd=cwd,
        check=False,
        preexec_fn=_limit_address_space,
        timeout=HANG_GUARD_S,
    )


TOY = BAD.parent / "good" / "toy.yaml"


def generated_cases(tmp: Path, monkeypatch: pytest.MonkeyPatch) -> dict[Path, Expected]:
    """Spec paths that cannot live in git as themselves, each with the error it must produce."""
    cases: dict[Path, Expected] = {}

    def case(path: Path, text: str, line: int | None = None, field: str = "<spec>") -> None:
        cases[path] = Expected(field, text, path.name, line)

    big = tmp / "big.yaml"
    with big.open("wb") as out:
        out.truncate(60 << 20)  # 60 MB, sparse
    case(big, "the spec file is larger than the limit of 1 MiB (1048576 bytes)")
    os.mkfifo(tmp / "fifo.yaml")
    case(tmp / "fifo.yaml", "the spec file is a FIFO (named pipe), not a regular file")
    (tmp / "directory.yaml").mkdir()
    case(tmp / "directory.yaml", "the spec file is a directory, not a regular file")
    case(Path("/dev/zero"), "the spec file is a character device, not a regular file")
    monkeypatch.chdir(tmp)  # a socket's path must be short: bind it by its relative name
    with socket.socket(socket.AF_UNIX) as sock:
        sock.bind("socket.yaml")
    monkeypatch.undo()
    case(tmp / "socket.yaml", "the spec file is a socket, not a regular file")
    os.mkfifo(tmp / "base_fifo.yaml")
    (tmp / "extends_fifo.yaml").write_text("extends: base_fifo.yaml\n")
    cases[tmp / "extends_fifo.yaml"] = Expected(
        "<spec>", "the spec file is a FIFO (named pipe), not a regular file", "base_fifo.yaml", None
    )
    for i in range(20):
        (tmp / f"link{i:02d}.yaml").write_text(f"extends: link{i + 1:02d}.yaml\n")
    (tmp / "link20.yaml").write_text(f"extends: {TOY}\n")
    cases[tmp / "link00.yaml"] = Expected(
        "extends", "the extends chain is longer than the limit of 16 bases", "link16.yaml", 1
    )
    for char in ("\x01", "\x1b", "\x7f"):
        control = tmp / f"control_{ord(char):02x}.yaml"
        control.write_text(f"extends: {TOY}\nname: toy\ndescription: a{char}b\n")
        case(control, f"control character #x{ord(char):04x} is not allowed", 3)
    return cases


def test_hostile_specs_exit_2_within_limits(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Every hostile case, committed or generated, in one `spec validate` under the memory limit."""
    cases = {case: expectation(case) for case in HOSTILE} | generated_cases(tmp_path, monkeypatch)
    result = _hostile_cli("spec", "validate", *map(str, cases))
    assert result.returncode == 2, result.stderr[-3000:]
    missing = [f"{path}: {want}" for path, want in cases.items() if not want.found_in(result.stderr)]
    assert not missing, "\n".join(missing) + f"\nnot found in:\n{result.stderr[-3000:]}"
    assert "Traceback" not in result.stderr


@pytest.mark.parametrize("command", [["spec", "show"], ["run", "--runs-dir", "runs"]], ids=["show", "run"])
def test_every_command_that_loads_a_spec_refuses_hostile_ones(command: list[str], tmp_path: Path) -> None:
    """`spec show` and `run` go through the same loader: exit 2, the file named, nothing run or written."""
    os.mkfifo(tmp_path / "fifo.yaml")
    case = tmp_path / "spec.yaml"
    case.write_text((BAD / "billion_laughs.yaml").read_text() + "extends: fifo.yaml\n")
    result = _hostile_cli(*command, str(case), cwd=tmp_path)
    assert result.returncode == 2, result.stderr[-3000:]
    assert re.search(
        r"^error: \S*spec\.yaml:\d+: lol4: the spec holds more than the limit", result.stderr, re.M
    )
    assert "Traceback" not in result.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo.yaml", "spec.yaml"]


def _cli(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run(
        [sys.executable, "-m", "abstractor", *args], capture_output=True, text=True, env=env, check=False
    )


def test_real_process_exit_code_and_no_traceback() -> None:
    result = _cli("spec", "validate", str(BAD / "yaml_unclosed_bracket.yaml"))
    assert result.returncode == 2
    assert "yaml_unclosed_bracket.yaml:4: <spec>: YAML syntax error" in result.stderr
    assert "Traceback" not in result.stderr


def test_debug_shows_traceback() -> None:
    result = _cli("--debug", "spec", "validate", str(BAD / "yaml_unclosed_bracket.yaml"))
    assert result.returncode == 2
    assert "Traceback" in result.stderr


def test_override_errors_name_the_override(spec_dir: Path) -> None:
    result = CliRunner().invoke(
        app, ["spec", "show", str(spec_dir / "good" / "toy.yaml"), "-o", "training.epochs=-1"]
    )
    assert result.exit_code == 2
    assert (
        "override '-o training.epochs=-1': training.epochs: input should be greater than 0" in result.stderr
    )


def test_unknown_profile(spec_dir: Path) -> None:
    result = CliRunner().invoke(
        app, ["spec", "show", str(spec_dir / "good" / "toy.yaml"), "--profile", "smok"]
    )
    assert result.exit_code == 2
    assert "profiles: no profile 'smok'; did you mean 'smoke'?" in result.stderr


@pytest.mark.parametrize(
    ("value", "field"),
    [
        (".nan", "sample_dt"),
        ("-.Inf", "sample_dt"),
        ("1.0e+400", "sample_dt"),
        ("[1.0, {b: .NaN}]", "sample_dt[1].b"),
    ],
)
def test_override_values_must_be_finite(spec_dir: Path, value: str, field: str) -> None:
    override = f"sample_dt={value}"
    result = CliRunner().invoke(app, ["spec", "show", str(spec_dir / "good" / "toy.yaml"), "-o", override])
    assert result.exit_code == 2, result.output
    assert (
        f"override '-o {override}': {field}: '" in result.stderr and "is not a finite number" in result.stderr
    )


def test_spec_models_refuse_non_finite_numbers_that_bypass_the_loader(spec_dir: Path) -> None:
    tree = load_tree(spec_dir / "good" / "toy.yaml")
    tree.data["sample_dt"] = math.inf
    with pytest.raises(SpecError) as info:
        validate_tree(tree)
    assert any(i.path == ("sample_dt",) and "finite number" in i.message for i in info.value.issues)


def test_troubleshooting_names_every_loader_limit() -> None:
    """The troubleshooting page quotes each limit as the loader states it, so a changed limit shows up."""
    text = (BAD.parents[2] / "docs" / "troubleshooting.md").read_text(encoding="utf-8")
    for sentence in (
        f"larger than the limit of {reader.MAX_FILE_BYTES // (1 << 20)} MiB ({reader.MAX_FILE_BYTES} bytes)",
        f"nests deeper than the limit of {reader.MAX_DEPTH} levels",
        f"more than the limit of {reader.MAX_VALUES} values",
        f"longer than the limit of {reader.MAX_EXTENDS} bases",
        f"wider than the limit of {reader.MAX_INT_BITS} bits",
    ):
        assert sentence in text, sentence
