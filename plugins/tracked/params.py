"""The `mujoco.tracked` backend's params and regime params."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class TrackedParams(_Strict):
    """Parameters of the tracked-vehicle backend."""

    vehicle: Literal["m113"] = Field(default="m113", description="Which vehicle model to build.")
    physics_dt: float = Field(default=0.002, gt=0, le=0.004, description="Physics step in seconds.")
    settle_s: float = Field(default=1.0, ge=0.2, description="Seconds of gravity ramp and rest in reset().")


class TrackedRegime(_Strict):
    """Mode and terrain of one regime."""

    mode: Literal["drive", "reach"] = Field(
        default="drive",
        description="drive: the vehicle moves, the arm is fixed at HOME; reach: the vehicle is fixed, the arm moves.",
    )
    terrain: Literal["flat"] = Field(default="flat", description="Terrain kind (rigid flat ground).")
