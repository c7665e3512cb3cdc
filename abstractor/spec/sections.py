"""The spec's building blocks: the strict base model, the constrained number types, the plugin sections
and what the robot offers an abstraction (regimes, state and action channels, context variables).

Open sets (backends, excitations, derived outputs, models, tasks, shields, learners) are plugin
sections: ``{plugin: <name>, params: {...}}``; the params are validated by the params model that
plugin registered (see `abstractor.spec.check`).
"""

from __future__ import annotations

from typing import Annotated, Any, ClassVar, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

Identifier = Annotated[str, Field(pattern=r"^[A-Za-z_][A-Za-z0-9_]*$", max_length=64)]
PositiveInt = Annotated[int, Field(gt=0)]
PositiveFloat = Annotated[float, Field(gt=0)]
Fraction = Annotated[float, Field(ge=0, le=1)]


class StrictModel(BaseModel):
    """Base of every spec model: unknown keys are errors, no type coercion, immutable, finite numbers."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)


class PluginSection(StrictModel):
    """A section that names a plugin of `kind` and its parameters."""

    kind: ClassVar[str] = ""

    plugin: str = Field(description="Registered name of the plugin (see `abstractor plugins list`).")
    params: dict[str, Any] = Field(
        default_factory=dict,
        description="Parameters of the plugin, validated by the params model the plugin registered.",
    )


class BackendSection(PluginSection):
    """The high-fidelity simulator."""

    kind: ClassVar[str] = "backend"


class ExcitationSection(PluginSection):
    """The command generator used for data collection."""

    kind: ClassVar[str] = "excitation"


class ModelSection(PluginSection):
    """The learned dynamics model architecture."""

    kind: ClassVar[str] = "model"

    ensemble: PositiveInt = Field(
        default=1,
        description="Members trained on the same data from different seeds (member i from training.seed + i); "
        "the NRD predicts their mean and reports their disagreement.",
        exclude_if=lambda n: n == 1,  # one model: not dumped, so older stage keys still hold
    )
    bootstrap: bool = Field(
        default=False,
        description="Train each member on its own bootstrap resample of the training episodes (member 0 keeps "
        "them all when there is one member).",
        exclude_if=lambda on: not on,
    )


class TaskSection(PluginSection):
    """The RL task: observations, reward, terminations, resets and action processing."""

    kind: ClassVar[str] = "task"


class ShieldSection(PluginSection):
    """A safety filter on proposed actions."""

    kind: ClassVar[str] = "shield"


class Uncertainty(StrictModel):
    """How the policy learns with an NRD ensemble's disagreement (RWM-U style)."""

    penalty: Annotated[float, Field(ge=0)] = Field(
        default=0.0, description="Reward minus penalty × disagreement, per policy step."
    )
    terminate_above: PositiveFloat | None = Field(
        default=None,
        description="End an episode whose disagreement exceeds this value (normalized Δz units).",
    )
    member: Literal["random", "mean"] = Field(
        default="mean",
        description="Which prediction drives an env: a member drawn per env at each reset (as RWM-U), or the mean.",
    )


class LearnerSection(PluginSection):
    """The policy-learning algorithm and the NRD environment it learns in."""

    kind: ClassVar[str] = "learner"

    num_envs: PositiveInt = Field(default=256, description="Parallel environments inside the frozen NRD.")
    nrd_context: PositiveInt | None = Field(
        default=None,
        description="Recompute the last k tokens every step (the paper's k=16); None: stream from the "
        "model's KV cache when it can, else recompute its receptive field.",
    )
    references_per_regime: PositiveInt = Field(
        default=20, description="Training references cut from held-out recordings of each training regime."
    )
    max_diverged_fraction: Fraction = Field(
        default=0.01,
        description="Stop learning when, in one learner iteration, more than this fraction of env steps had an "
        "NRD state that was non-finite or beyond a state bound by more than one step's delta std (before the clamp), "
        "or a non-finite reward.",
    )
    uncertainty: Uncertainty | None = Field(
        default=None,
        description="Penalise or end episodes where the NRD ensemble's members disagree (needs model.ensemble > 1).",
        exclude_if=lambda u: u is None,
    )


class DerivedSection(PluginSection):
    """An output computed analytically from the predicted state, y = G(z)."""

    kind: ClassVar[str] = "derived"

    inputs: dict[str, str] = Field(
        default_factory=dict,
        description="Maps each input the derived plugin needs to the name of a state or action channel, or to "
        "`<entry>.<output>`: an output of a derived entry declared before this one (e.g. a floating base's pose).",
    )
    truth: dict[str, str] = Field(
        default_factory=dict,
        description="Backend signal of each output, read from the simulator in transfer instead of integrated.",
    )


class Regime(StrictModel):
    """An operating regime (terrain, mode) of the backend."""

    backend: dict[str, Any] = Field(
        default_factory=dict,
        description="Backend settings of this regime, validated by the backend's regime params model.",
    )
    context: dict[str, str] = Field(
        default_factory=dict, description="Value of each context variable in this regime."
    )
    excitation: dict[str, Any] = Field(
        default_factory=dict,
        description="Overrides of the excitation params in this regime (e.g. gentler maneuvers on soil).",
    )
    held_out: bool = Field(
        default=False, description="Never used for training or selection; evaluated zero-shot only."
    )
    description: str = Field(default="", description="Free text.")


class SignalChannel(StrictModel):
    """A named channel bound to one backend signal."""

    name: Identifier = Field(description="Channel name used by tasks, derived inputs and reports.")
    signal: str = Field(description="Name of the backend signal (see `abstractor plugins show BACKEND`).")


class Channel(SignalChannel):
    """A backend signal assigned to the recurrent state."""

    circular: bool | None = Field(
        default=None,
        description="Unwrap per episode before differencing; defaults to the signal's catalog entry.",
    )
    bounds: tuple[float | None, float | None] | None = Field(
        default=None,
        description="Physical [low, high] of the channel (null: that side unbounded). NRD rollouts (open "
        "loop, policy training) clip every predicted state into it, e.g. the forward speed of a vehicle "
        "without a reverse gear, which a learned model would otherwise let drift through zero at rest.",
        exclude_if=lambda bounds: bounds is None,  # unset: not dumped, so older stage keys still hold
    )
    integral_of: str | None = Field(
        default=None,
        description="Name of the state channel that is this channel's time derivative (e.g. a joint angle's "
        "rate): NRD rollouts integrate it, x_{t+1} = x_t + dt·(ẋ_t + ẋ_{t+1})/2, instead of learning it "
        "(its loss weight is 0); it stays a model input.",
        exclude_if=lambda name: name is None,  # unset: not dumped, so older stage keys still hold
    )

    @model_validator(mode="after")
    def _ordered_bounds(self) -> Channel:
        if self.bounds is not None:
            low, high = self.bounds
            if low is None and high is None:
                raise ValueError("bounds names at least one side (low or high); omit it for none")
            if low is not None and high is not None and not low < high:
                raise ValueError(f"bounds low {low} must be below high {high}")
        return self


class ActionChannel(SignalChannel):
    """A backend command signal used as a model input."""

    range: tuple[float, float] | None = Field(
        default=None, description="Allowed [low, high]; defaults to the command signal's bounds."
    )


class ContextVariable(StrictModel):
    """A categorical regime label fed to the model, never to the policy."""

    values: tuple[Identifier, ...] = Field(min_length=1, description="The categories, in code order.")
    encoding: Literal["one_hot"] = Field(default="one_hot", description="How a value becomes a code.")
