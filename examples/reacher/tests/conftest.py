"""Make the plugins of this distribution available to its tests.

Installed (`pip install examples/reacher`), abstractor finds them through the distribution's
`abstractor.plugins` entry point, loaded here before the test modules import the package. From a
plain checkout the package is put on `sys.path` and imported, which registers its plugins the same
way the entry point would (their origin then reads "module abstractor_reacher...").
"""

from __future__ import annotations

import os
import sys
from importlib import metadata
from pathlib import Path

# Headless rendering: MuJoCo fixes its GL backend at first import.
if not os.environ.get("DISPLAY"):
    os.environ.setdefault("MUJOCO_GL", "egl")

ROOT = Path(__file__).resolve().parents[1]

try:
    metadata.distribution("abstractor-reacher")
except metadata.PackageNotFoundError:
    sys.path.insert(0, str(ROOT))
    import abstractor_reacher  # noqa: F401  (registers the plugins)
else:
    from abstractor.registry import load_plugins

    # Before any test module imports the package: registered by the entry point, the plugins' origin
    # is this distribution (imported first, it would be "module abstractor_reacher...").
    load_plugins()
