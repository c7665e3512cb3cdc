"""Helpers for backends built on MuJoCo: its silent resets, and a fingerprint of what a backend builds.

MuJoCo checks every step for a position, velocity or acceleration that is NaN, infinite or huge
(above 1e10); on one it resets `MjData` to the model's initial state, counts a warning and goes on.
The state a backend reads afterwards is finite, so an ``isfinite`` check sees a jump back to the
start pose, not a blow-up. `BadStateWatch` reads those warning counters instead.

Nothing here imports MuJoCo: the watch takes the module and the `MjData` it watches, and
`mujoco_fingerprint` reads the installed version from the package metadata.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
from typing import Any

from abstractor.contracts.backend import StepInfo

BAD_STATE_WARNINGS = {
    "mjWARN_BADQPOS": "qpos",
    "mjWARN_BADQVEL": "qvel",
    "mjWARN_BADQACC": "qacc",
    "mjWARN_BADCTRL": "ctrl",
}
"""MuJoCo's warnings of a bad state (it resets the data) or a bad control (it drops every actuator force)."""


class BadStateWatch:
    """Tells whether MuJoCo reset a bad state (or dropped a bad control) since the last `arm`.

    MuJoCo's reset clears every warning counter and then counts the warning that caused it, so a
    counter does not grow on a second reset; `arm` zeroes the counters and `check` reports any that
    is not zero. Call `arm` at the start of `Simulation.reset` (a blow-up while settling is then
    reported by the first step) and `check` at the end of every `Simulation.step`.

    Args:
        mujoco: The imported ``mujoco`` module.
        data: The `mujoco.MjData` the simulation steps.
    """

    def __init__(self, mujoco: Any, data: Any) -> None:
        self.data = data
        self.kinds = [
            (int(getattr(mujoco.mjtWarning, name)), short) for name, short in BAD_STATE_WARNINGS.items()
        ]

    def arm(self) -> None:
        """Zero the counters of the bad-state warnings."""
        for kind, _ in self.kinds:
            self.data.warning[kind].number = 0

    def check(self) -> StepInfo | None:
        """``StepInfo(unstable=True)`` naming the bad quantities when MuJoCo found one, else None."""
        bad = [short for kind, short in self.kinds if self.data.warning[kind].number > 0]
        state = [short for short in bad if short != "ctrl"]
        if state:
            reason = f"MuJoCo reset a non-finite or huge state (bad {', '.join(state)})"
            return StepInfo(unstable=True, reason=reason)
        if bad:
            return StepInfo(unstable=True, reason="MuJoCo dropped a non-finite or huge control")
        return None


def mujoco_version() -> str:
    """The installed MuJoCo's version (``mujoco.__version__``), read without importing it."""
    try:
        return importlib.metadata.version("mujoco")
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def mujoco_fingerprint(mjcf: str, physics: Any) -> str:
    """A sha256 (hex) of a generated model, the numbers a backend builds it from and MuJoCo's version.

    Args:
        mjcf: The MJCF text the backend compiles.
        physics: JSON-serialisable numbers the backend simulates with beyond the MJCF (dataclass
            fields, validated params); anything else is rendered with `repr`.
    """
    text = json.dumps(
        {"mjcf": mjcf, "physics": physics, "mujoco": mujoco_version()}, sort_keys=True, default=repr
    )
    return hashlib.sha256(text.encode()).hexdigest()
