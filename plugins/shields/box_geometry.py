"""Box geometry of the `fk_box_clearance` shield: box signed distances, box sample points, and the
joints, link boxes and adjacency of an arm read from its MJCF by MuJoCo's compiler."""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from abstractor.contracts.kinematics import resolve_model_path
from abstractor.errors import UsageError


def box_sdf(points: torch.Tensor, center: torch.Tensor, half: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Signed distance of points to axis-aligned boxes (negative inside).

    Args:
        points: Points in the box frame, their coordinates along `dim`. Shape: (..., 3) by default.
        center: Box centres, broadcastable against `points`. Shape: (..., 3).
        half: Box half-extents, broadcastable against `points`. Shape: (..., 3).
        dim: The coordinate axis of `points`, `center` and `half`.

    Returns:
        ‖max(|x − c| − h, 0)‖₂ + min(maxᵢ(|xᵢ − cᵢ| − hᵢ), 0): `points`' shape without `dim`. (Its
        gradient is NaN for points inside or on the box: the norm is a plain square root, for speed.)
    """
    excess = points - center
    if torch.is_grad_enabled() and (points.requires_grad or center.requires_grad or half.requires_grad):
        excess = excess.abs() - half
        inside = excess.amax(dim=dim).clamp(max=0)
        return excess.clamp(min=0).square().sum(dim=dim).sqrt() + inside
    # The same, in place on the fresh `excess` (a large intermediate: in place is about twice as fast).
    excess.abs_().sub_(half)
    inside = excess.amax(dim=dim).clamp_(max=0)
    return excess.clamp_(min=0).square_().sum(dim=dim).sqrt_().add_(inside)


def box_sdf_min(points: tuple[torch.Tensor, torch.Tensor, torch.Tensor], half: torch.Tensor) -> torch.Tensor:
    """The least `box_sdf` over a set of points, one box per row, with the coordinates as separate slabs.

    Args:
        points: x, y and z of the points relative to the box centre, in the box frame; each of shape
            (batch, n). (Contiguous slabs instead of a trailing axis of 3: about 20 % faster on a CPU.)
        half: The box's half-extents. Shape: (3,).

    Returns:
        min over the n points of box_sdf. Shape: (batch,).
    """
    grad = torch.is_grad_enabled() and any(p.requires_grad for p in points)
    excess = [p.abs() - h for p, h in zip(points, half, strict=True)]
    deepest = torch.maximum(torch.maximum(excess[0], excess[1]), excess[2]).amin(dim=1)
    if grad:
        outside = sum(e.clamp(min=0).square() for e in excess)
    else:  # in place on the fresh `excess`
        outside = excess[0].clamp_(min=0).square_()
        outside.add_(excess[1].clamp_(min=0).square_()).add_(excess[2].clamp_(min=0).square_())
    assert isinstance(outside, torch.Tensor)
    # A point inside gives a negative distance, below every point outside.
    return torch.where(deepest < 0, deepest, outside.amin(dim=1).sqrt())


def edge_samples(length: float, spacing: float) -> int:
    """Interior samples on an edge of `length` so that neighbours are at most `spacing` apart."""
    return max(math.ceil(length / spacing - 1e-9) - 1, 0)


def box_samples(center: np.ndarray, half: np.ndarray, spacing: float) -> np.ndarray:
    """Sample points of one box: its 8 corners, its centre, then the interior points of its 12 edges.

    Each edge of length ℓ = 2·hₐ gets `edge_samples(ℓ, spacing)` evenly spaced interior points.

    Args:
        center: Box centre. Shape: (3,).
        half: Box half-extents. Shape: (3,).
        spacing: Largest distance between neighbouring samples along an edge (m).

    Returns:
        Shape: (9 + 4·Σₐ edge_samples(2·hₐ, spacing), 3).
    """
    center, half = np.asarray(center, dtype=float), np.asarray(half, dtype=float)
    corners = np.array(list(itertools.product((-1.0, 1.0), repeat=3)))
    unit = [corners, np.zeros((1, 3))]
    for axis in range(3):
        n = edge_samples(2 * half[axis], spacing)
        if n == 0:
            continue
        others = [a for a in range(3) if a != axis]
        along = np.linspace(-1.0, 1.0, n + 2)[1:-1]
        for signs in itertools.product((-1.0, 1.0), repeat=2):
            edge = np.zeros((n, 3))
            edge[:, axis] = along
            edge[:, others] = signs
            unit.append(edge)
    return center + np.concatenate(unit) * half


@dataclass(frozen=True)
class ArmGeometry:
    """What the shield reads from an arm's MJCF (via MuJoCo's compiler).

    Attributes:
        joints: The hinge and slide joints, in the model's order.
        lower: Their lower limits (rad or m). Shape: (n,).
        upper: Their upper limits. Shape: (n,).
        links: The bodies carrying a box geom, in the model's order.
        box_center: Each link's box centre in its body frame (m). Shape: (links, 3).
        box_half: Each link's box half-extents (m). Shape: (links, 3).
        adjacent: Link pairs never checked against each other: a body and its parent, and any two
            bodies welded together (no joint between them).
    """

    joints: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    links: tuple[str, ...]
    box_center: np.ndarray
    box_half: np.ndarray
    adjacent: frozenset[frozenset[str]]


@functools.cache
def arm_geometry(model: str) -> ArmGeometry:
    """Read an arm's joints, link boxes and adjacency from its MJCF.

    Raises:
        UsageError: a link with several box geoms or a rotated one, a joint that is neither a limited
            hinge nor a limited slide, or no box geom at all.
    """
    import mujoco

    path = resolve_model_path(model)
    m = mujoco.MjModel.from_xml_path(str(path))

    def name(kind: Any, index: int) -> str:
        return str(mujoco.mj_id2name(m, kind, index))

    joints, lower, upper = [], [], []
    for j in range(m.njnt):
        if (
            int(m.jnt_type[j]) not in (int(mujoco.mjtJoint.mjJNT_HINGE), int(mujoco.mjtJoint.mjJNT_SLIDE))
            or not m.jnt_limited[j]
        ):
            raise UsageError(
                f"fk_box_clearance: joint '{name(mujoco.mjtObj.mjOBJ_JOINT, j)}' of {model} is not a limited hinge or slide"
            )
        joints.append(name(mujoco.mjtObj.mjOBJ_JOINT, j))
        lower.append(float(m.jnt_range[j, 0]))
        upper.append(float(m.jnt_range[j, 1]))
    boxes: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    for g in range(m.ngeom):
        if int(m.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_BOX):
            continue
        body = int(m.geom_bodyid[g])
        label = name(mujoco.mjtObj.mjOBJ_BODY, body)
        if body in boxes:
            raise UsageError(f"fk_box_clearance: body '{label}' of {model} has more than one box geom")
        if not np.allclose(m.geom_quat[g], (1, 0, 0, 0), atol=1e-12):
            raise UsageError(
                f"fk_box_clearance: the box of body '{label}' is rotated in its frame; boxes must be axis-aligned"
            )
        boxes[body] = (np.array(m.geom_pos[g], dtype=float), np.array(m.geom_size[g], dtype=float))
    if not boxes:
        raise UsageError(f"fk_box_clearance: {model} has no box geoms to check")
    order = sorted(boxes)
    links = tuple(name(mujoco.mjtObj.mjOBJ_BODY, b) for b in order)
    group = {b: b for b in range(m.nbody)}  # the body each one is welded to, up the tree
    for b in range(1, m.nbody):
        if m.body_jntnum[b] == 0 and int(m.body_parentid[b]) in boxes:
            group[b] = group[int(m.body_parentid[b])]
    adjacent = {
        frozenset(
            (name(mujoco.mjtObj.mjOBJ_BODY, b), name(mujoco.mjtObj.mjOBJ_BODY, int(m.body_parentid[b])))
        )
        for b in order
    }
    adjacent |= {
        frozenset((name(mujoco.mjtObj.mjOBJ_BODY, a), name(mujoco.mjtObj.mjOBJ_BODY, b)))
        for a in order
        for b in order
        if a != b and group[a] == group[b]
    }
    return ArmGeometry(
        joints=tuple(joints),
        lower=np.array(lower),
        upper=np.array(upper),
        links=links,
        box_center=np.stack([boxes[b][0] for b in order]),
        box_half=np.stack([boxes[b][1] for b in order]),
        adjacent=frozenset(adjacent),
    )
