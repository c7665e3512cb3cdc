"""gymnasium's 2-link planar reacher (`gymnasium/envs/mujoco/assets/reacher.xml`), edited in memory.

The MJCF is read from the installed gymnasium package (never copied). Two edits:

- the `target` body and its two slide joints are removed: the goal belongs to the task, not to the
  simulator, so the model has exactly the arm's two hinges (nq = nv = nu = 2);
- the arm's top-level body `body0` (at z = 0.01 m) is wrapped in a body `base` at the origin.
  Pinocchio 4.1's MJCF loader ignores the `pos` of a top-level body, which would put the arm 0.01 m
  low; below the wrapper it places `body0` correctly, so Pinocchio's and MuJoCo's fingertips agree.

Everything else is gymnasium's: RK4 with a 0.01 s timestep, joint armature 1 and damping 1, joint0
unlimited, joint1 limited to ±3 rad, two motors with ctrl in [−1, 1] and gear 200 (N·m per unit),
no contacts (every geom has contype 0). The plane of motion is horizontal (both hinges about z,
gravity along −z), so gravity does no work on the arm.
"""

from __future__ import annotations

import functools
import importlib.resources
import xml.etree.ElementTree as ET

JOINTS = ("joint0", "joint1")
"""The arm's hinges, base first (the model's qpos order)."""
TIP_BODY = "fingertip"
"""The body whose origin is the fingertip."""
BASE_BODY = "base"
"""The wrapper body at the origin (see the module docstring)."""
JOINT1_LIMIT = 3.0
"""|joint1| limit of the MJCF (rad); joint0 is unlimited."""
GEAR = 200.0
"""Motor gear of both actuators (N·m per unit of ctrl)."""
LINK0 = 0.1
"""Distance joint0 → joint1 (m)."""
LINK1 = 0.11
"""Distance joint1 → fingertip (m); the reach is LINK0 + LINK1 = 0.21 m."""


def gymnasium_xml() -> str:
    """The unedited `reacher.xml` of the installed gymnasium.

    Raises:
        FileNotFoundError: the installed gymnasium ships no MuJoCo reacher asset.
    """
    asset = importlib.resources.files("gymnasium").joinpath("envs", "mujoco", "assets", "reacher.xml")
    return asset.read_text(encoding="utf-8")


@functools.cache
def reacher_xml() -> str:
    """The edited MJCF (no target body; the arm wrapped in a `base` body at the origin)."""
    root = ET.fromstring(gymnasium_xml())
    world = root.find("worldbody")
    if world is None:
        raise RuntimeError("gymnasium's reacher.xml has no worldbody")
    for body in world.findall("body"):
        if body.get("name") == "target":
            world.remove(body)
    arm = world.find("body[@name='body0']")
    if arm is None:
        raise RuntimeError("gymnasium's reacher.xml has no top-level body 'body0'")
    position = list(world).index(arm)
    world.remove(arm)
    base = ET.Element("body", {"name": BASE_BODY, "pos": "0 0 0"})
    base.append(arm)
    world.insert(position, base)
    return ET.tostring(root, encoding="unicode")
