"""The params of the `fk_box_clearance` shield: the arm's model, its obstacle box and ground, the check.

`FkBoxClearanceParams` names the arm's MJCF, which links stand on or near the vehicle, the vehicle's
axis-aligned box and the ground height in the model's root frame, the margin, the path checks, the
edge sampling and the fallback of `plugins.shields.fk_clearance.FkBoxClearance`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from abstractor.contracts.kinematics import resolve_model_path


def _vector(values: list[float], what: str) -> list[float]:
    if len(values) != 3:
        raise ValueError(f"{what} must have 3 entries (x, y, z), got {len(values)}")
    return values


class FkBoxClearanceParams(BaseModel):
    """Params of `fk_box_clearance`: the arm's model, its obstacle box and ground, in the model's root frame."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    model: str = Field(
        description="The arm's MJCF (package://, python://module:function or a path, as `pinocchio_fk` reads "
        "it): its joints, in order, are the setpoint's, their limits the clip; every body with a box geom "
        "(axis-aligned in the body frame) is a checked link."
    )
    mounted_links: list[str] = Field(
        default_factory=list,
        description="Links standing on the vehicle: never checked against the vehicle box.",
    )
    proximal_links: list[str] = Field(
        default_factory=list,
        description="Links checked against the vehicle box padded by max(edge_spacing / 2 − margin, 0) only; "
        "every other link gets `vehicle_pad` (the paper's check).",
    )
    vehicle_box_min: list[float] = Field(
        description="Lower corner (x, y, z) of the vehicle's axis-aligned box in the model's root frame (m).",
    )
    vehicle_box_max: list[float] = Field(
        description="Upper corner (x, y, z) of the vehicle's axis-aligned box in the model's root frame (m).",
    )
    vehicle_pad: float = Field(
        default=0.2,
        ge=0,
        description="Padding added to every side of the vehicle box for the distal links (m).",
    )
    ground_z: float = Field(description="Height of the ground plane in the model's root frame (m).")
    margin: float = Field(
        default=0.03, ge=0, description="`filter` rejects configurations whose clearance is below this (m)."
    )
    checks: int = Field(
        default=5,
        ge=1,
        description="Configurations checked along the joint-space path, at fractions k/checks, k = 1..checks.",
    )
    edge_spacing: float = Field(
        default=0.1,
        gt=0,
        description="Largest distance between neighbouring sample points along any edge of a link's box (m).",
    )
    fallback: Literal["hold", "slide", "project"] = Field(
        default="hold",
        description="Where the path to a proposal is not clear: `hold` the current setpoint (the paper); "
        "`slide`: take the longest clear partial step that moves only some joints (all but one, or one), so an "
        "arm pressed against an obstacle moves along it instead of stalling; `project`: the clear candidate "
        "that goes farthest along the proposal among those partial steps, the step shortened to 1/2 and 1/4, "
        "and the step with its component into the obstacle removed (the clearance gradient at the current "
        "setpoint, by central differences), with and without a small push away from it, at full and half "
        "length. Either way the proposal counts as rejected.",
    )

    @field_validator("vehicle_box_min", "vehicle_box_max")
    @classmethod
    def _three(cls, values: list[float]) -> list[float]:
        return _vector(values, "a vehicle box corner")

    @field_validator("model")
    @classmethod
    def _exists(cls, value: str) -> str:
        resolve_model_path(value)
        return value

    @model_validator(mode="after")
    def _ordered(self) -> FkBoxClearanceParams:
        if any(lo >= hi for lo, hi in zip(self.vehicle_box_min, self.vehicle_box_max, strict=True)):
            raise ValueError(
                f"vehicle_box_min {self.vehicle_box_min} must be below vehicle_box_max {self.vehicle_box_max}"
            )
        return self
