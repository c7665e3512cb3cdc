"""The `fk_box_clearance` shield: the NRD paper's FK box-SDF clearance check of the tracked vehicle's arm.

Forward kinematics (`plugins.derived.arm_fk.ArmKinematics`) places the 7 collision links of
`plugins.tracked.arm.LINKS`, each an axis-aligned box in its link frame, sampled at its 8 corners and
its centre (63 points). With the box signed distance

    d(x; c, h) = ‖max(|x − c| − h, 0)‖₂ + min(maxᵢ(|xᵢ − cᵢ| − hᵢ), 0)

(negative inside, the Euclidean distance outside), the clearance of a configuration is

    κ = min(κ_ground, κ_vehicle, κ_self),
    κ_ground  = min over all 63 points of z − z_ground,
    κ_vehicle = min over the points of the distal links (elbow, wrist, end effector, fingers) of d to
                the vehicle's axis-aligned box padded by `vehicle_pad`,
    κ_self    = min over ordered non-adjacent link pairs (i, j) of d of link i's points in link j's box,
                expressed in link j's frame (both orders of every pair).

All of it is in the arm-base frame. `filter` holds the current setpoint when any of `checks`
configurations on the straight joint-space path to the (clipped) proposal has κ below `margin`.

Consequences of the paper's definition with this arm's geometry (checked against MuJoCo in
tests/plugins/test_fk_shield.py):

- The proximal links (shoulder, biceps) are not checked against the vehicle (the shoulder stands on
  the roof, inside the padded box). The biceps dipping into the hull's front edge (shoulder pitch
  below about −0.23 rad with |yaw| below about 0.5) is therefore missed where no distal point is near
  the padded box: about 1 % of uniformly drawn configurations, up to 0.16 m deep.
- κ_self includes the wrist–finger pairs, rigidly 0.1 m apart, so κ ≤ 0.1 m everywhere and the
  observation κ̂ ≤ 0.2.
- With the default ground (1.83 m below the arm base) the arm's lowest point stays about 0.3 m above
  it: κ_ground only matters for a raised `ground_z`.
"""

from __future__ import annotations

import itertools

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from abstractor import registry as reg
from abstractor.contracts.shield import Shield
from plugins.derived.arm_fk import LINK_NAMES, ArmKinematics, arm_kinematics
from plugins.tracked.arm import JOINTS, LINKS, LOWER, UPPER, adjacent_pairs

DISTAL_LINKS = ("elbow", "wrist", "end_effector", "finger_left", "finger_right")

# Hull of the tracked vehicle in its chassis frame, and the arm mount in that frame (m).
HULL_MIN_CHASSIS = (-4.17, -0.85, -0.13)
HULL_MAX_CHASSIS = (0.214, 0.85, 1.25)
ARM_BASE_IN_CHASSIS = (-0.3, 0.0, 1.25)
CHASSIS_HEIGHT = 0.58  # the chassis origin above the ground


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


def box_samples(center: np.ndarray, half: np.ndarray) -> np.ndarray:
    """The 8 corners and the centre of each box. (n, 3), (n, 3) → (n, 9, 3)."""
    signs = np.array([*itertools.product((-1.0, 1.0), repeat=3), (0.0, 0.0, 0.0)])  # (9, 3)
    return center[:, None, :] + signs[None, :, :] * half[:, None, :]


def _vector(values: list[float], what: str) -> list[float]:
    if len(values) != 3:
        raise ValueError(f"{what} must have 3 entries (x, y, z), got {len(values)}")
    return values


class FkBoxClearanceParams(BaseModel):
    """Params of `fk_box_clearance` (defaults: the tracked vehicle, in its arm-base frame)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    vehicle_box_min: list[float] = Field(
        default_factory=lambda: [a - b for a, b in zip(HULL_MIN_CHASSIS, ARM_BASE_IN_CHASSIS, strict=True)],
        description="Lower corner (x, y, z) of the vehicle's axis-aligned box in the arm-base frame (m).",
    )
    vehicle_box_max: list[float] = Field(
        default_factory=lambda: [a - b for a, b in zip(HULL_MAX_CHASSIS, ARM_BASE_IN_CHASSIS, strict=True)],
        description="Upper corner (x, y, z) of the vehicle's axis-aligned box in the arm-base frame (m).",
    )
    vehicle_pad: float = Field(
        default=0.2, ge=0, description="Padding added to every side of the vehicle box (m)."
    )
    ground_z: float = Field(
        default=-(ARM_BASE_IN_CHASSIS[2] + CHASSIS_HEIGHT),
        description="Height of the ground plane in the arm-base frame (m).",
    )
    margin: float = Field(
        default=0.03, ge=0, description="`filter` rejects configurations whose clearance is below this (m)."
    )
    checks: int = Field(
        default=5,
        ge=1,
        description="Configurations checked along the joint-space path, at fractions k/checks, k = 1..checks.",
    )

    @field_validator("vehicle_box_min", "vehicle_box_max")
    @classmethod
    def _three(cls, values: list[float]) -> list[float]:
        return _vector(values, "a vehicle box corner")

    @model_validator(mode="after")
    def _ordered(self) -> FkBoxClearanceParams:
        if any(lo >= hi for lo, hi in zip(self.vehicle_box_min, self.vehicle_box_max, strict=True)):
            raise ValueError(
                f"vehicle_box_min {self.vehicle_box_min} must be below vehicle_box_max {self.vehicle_box_max}"
            )
        return self


@reg.shields.register("fk_box_clearance", params=FkBoxClearanceParams)
class FkBoxClearance(Shield):
    """Arm safety shield: FK box-SDF clearance to the ground, the vehicle box and the arm's own links.

    Setpoints are the arm's joint angles in `plugins.tracked.arm.JOINTS` order (rad), shape (batch, 4).
    `clearance` is the raw κ (m, negative: in collision); `filter` clips proposals to the joint limits
    and holds the current setpoint where any configuration on the way has κ < `margin`.

    Args:
        params: `FkBoxClearanceParams`.
        kinematics: The arm's forward kinematics; default the shared `arm_kinematics()`.
    """

    def __init__(self, params: BaseModel, kinematics: ArmKinematics | None = None) -> None:
        super().__init__(params)
        assert isinstance(params, FkBoxClearanceParams)
        self.kinematics = kinematics or arm_kinematics()
        center = np.array([link.box_center for link in LINKS], dtype=float)
        half = np.array([link.box_half for link in LINKS], dtype=float)
        lo, hi = np.array(params.vehicle_box_min), np.array(params.vehicle_box_max)
        adjacent = adjacent_pairs()
        pairs = [
            (i, j)
            for i, j in itertools.permutations(range(len(LINKS)), 2)
            if frozenset((LINKS[i].name, LINKS[j].name)) not in adjacent
        ]
        self.pairs = tuple((LINK_NAMES[i], LINK_NAMES[j]) for i, j in pairs)
        self._constants64 = {
            "samples": torch.as_tensor(box_samples(center, half)),  # (7, 9, 3) in link frames
            "box_center": torch.as_tensor(center),
            "box_half": torch.as_tensor(half),
            "vehicle_center": torch.as_tensor((lo + hi) / 2),
            "vehicle_half": torch.as_tensor((hi - lo) / 2 + params.vehicle_pad),
            "lower": torch.as_tensor(LOWER, dtype=torch.float64),
            "upper": torch.as_tensor(UPPER, dtype=torch.float64),
        }
        self._distal = torch.tensor([LINK_NAMES.index(name) for name in DISTAL_LINKS])
        self._pair_i = torch.tensor([i for i, _ in pairs])
        self._pair_j = torch.tensor([j for _, j in pairs])
        self._cache: dict[tuple[torch.dtype, torch.device], dict[str, torch.Tensor]] = {}

    def _constants(self, like: torch.Tensor) -> dict[str, torch.Tensor]:
        key = (like.dtype, like.device)
        if key not in self._cache:
            moved = {k: v.to(dtype=like.dtype, device=like.device) for k, v in self._constants64.items()}
            for name in ("_distal", "_pair_i", "_pair_j"):
                moved[name] = getattr(self, name).to(like.device)
            self._cache[key] = moved
        return self._cache[key]

    def _check(self, q: torch.Tensor, what: str) -> None:
        if q.ndim != 2 or q.shape[1] != len(JOINTS) or not q.is_floating_point():
            raise ValueError(
                f"fk_box_clearance: {what} must be a float tensor of shape (batch, {len(JOINTS)}), "
                f"got {q.dtype} {tuple(q.shape)}"
            )

    def link_points(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The 63 sample points and the link frames.

        Args:
            q: Joint angles (rad). Shape: (batch, 4).

        Returns:
            Points in the arm-base frame, shape (batch, 7, 9, 3) (corners, then the centre), and the
            link rotations (batch, 7, 3, 3) and origins (batch, 7, 3).
        """
        self._check(q, "q")
        c = self._constants(q)
        pose = self.kinematics(q)
        points = torch.einsum("blij,lkj->blki", pose.rotation, c["samples"]) + pose.translation[:, :, None]
        return points, pose.rotation, pose.translation

    def clearance_terms(self, setpoint: torch.Tensor) -> dict[str, torch.Tensor]:
        """κ_ground, κ_vehicle and κ_self (m), each of shape (batch,)."""
        c = self._constants(setpoint)
        params = self.params
        assert isinstance(params, FkBoxClearanceParams)
        points, rotation, translation = self.link_points(setpoint)
        ground = (points[..., 2] - params.ground_z).amin(dim=(1, 2))
        vehicle = box_sdf(points[:, c["_distal"]], c["vehicle_center"], c["vehicle_half"]).amin(dim=(1, 2))
        i, j = c["_pair_i"], c["_pair_j"]
        # Link i's samples in link j's frame: R_jᵀ R_i s + R_jᵀ (t_i − t_j), one pair per index p.
        rotation_j = rotation[:, j].transpose(-1, -2)  # (batch, pairs, 3, 3)
        relative = rotation_j @ rotation[:, i]
        offset = rotation_j @ (translation[:, i] - translation[:, j])[..., None]  # (batch, pairs, 3, 1)
        rotated = torch.einsum("psa,bpka->bpks", c["samples"][i], relative)  # (batch, pairs, 3, 9)
        # rotated + offset − c_j, with the (small) offset folded into the centre.
        own = box_sdf(rotated, c["box_center"][j][..., None] - offset, c["box_half"][j][..., None], dim=2)
        return {"ground": ground, "vehicle": vehicle, "self": own.amin(dim=(1, 2))}

    def clearance(self, setpoint: torch.Tensor) -> torch.Tensor:
        """Signed clearance κ of configurations (m; negative: in collision), not reduced by the margin.

        Args:
            setpoint: Joint angles (rad). Shape: (batch, 4).

        Returns:
            κ = min(κ_ground, κ_vehicle, κ_self) in `setpoint`'s dtype and on its device. Shape: (batch,).

        Raises:
            ValueError: `setpoint` is not a float tensor of shape (batch, 4).
        """
        terms = self.clearance_terms(setpoint)
        return torch.minimum(torch.minimum(terms["ground"], terms["vehicle"]), terms["self"])

    def observation(self, q: torch.Tensor) -> torch.Tensor:
        """The paper's clearance observation κ̂ = clip(κ, −1 m, 1 m) / 0.5 m. (batch, 4) → (batch,)."""
        return self.clearance(q).clamp(-1.0, 1.0) / 0.5

    def filter(self, current: torch.Tensor, proposed: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Accept the clipped proposal where the path to it is clear, hold `current` elsewhere.

        The proposal is clipped to the joint limits; the configurations current + (k/checks)·(clipped −
        current), k = 1..checks (the endpoint included), are checked, each as one batch.

        Args:
            current: The current setpoints (rad). Shape: (batch, 4).
            proposed: The proposed setpoints (rad). Shape: (batch, 4).

        Returns:
            The filtered setpoints, shape (batch, 4) (`current` itself, unclipped, where rejected), and the
            bool rejected flags, shape (batch,).

        Raises:
            ValueError: the shapes are not (batch, 4) alike.
        """
        self._check(current, "current")
        self._check(proposed, "proposed")
        if current.shape != proposed.shape:
            raise ValueError(
                f"fk_box_clearance: current {tuple(current.shape)} and proposed {tuple(proposed.shape)} differ"
            )
        params = self.params
        assert isinstance(params, FkBoxClearanceParams)
        proposed = proposed.to(current)
        c = self._constants(current)
        clipped = torch.maximum(torch.minimum(proposed, c["upper"]), c["lower"])
        step = clipped - current
        rejected = torch.zeros(current.shape[0], dtype=torch.bool, device=current.device)
        for k in range(1, params.checks + 1):  # one batch per fraction: cheaper than one big batch
            rejected |= self.clearance(current + (k / params.checks) * step) < params.margin
        return torch.where(rejected[:, None], current, clipped), rejected
