"""The AbstractionSpec: pydantic v2 models, strict and frozen, every field described.

This module holds the recipe sections (collection, training, selection, transfer, refine, search) and
the `AbstractionSpec` that gathers every section; the base model, the plugin sections, the regimes
and the channels are in `abstractor.spec.sections`.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import Field

from abstractor.spec.sections import (
    ActionChannel,
    BackendSection,
    Channel,
    ContextVariable,
    DerivedSection,
    ExcitationSection,
    Fraction,
    Identifier,
    LearnerSection,
    ModelSection,
    PluginSection,
    PositiveFloat,
    PositiveInt,
    Regime,
    ShieldSection,
    StrictModel,
    TaskSection,
)


class Collection(StrictModel):
    """How the dataset is collected from the backend."""

    excitation: ExcitationSection = Field(description="The command generator.")
    episodes: dict[str, PositiveInt] = Field(description="Number of episodes to record per regime.")
    warmup_s: Annotated[float, Field(ge=0)] = Field(
        default=1.0, description="Seconds simulated and discarded before recording starts."
    )
    val_ratio: Annotated[float, Field(gt=0, lt=1)] = Field(
        default=0.2, description="Fraction of episodes in the validation split (by episode id)."
    )
    seed: int = Field(default=0, description="Base seed; episode seeds derive from it and the episode id.")
    workers: PositiveInt = Field(default=2, description="Parallel collector processes.")
    max_discarded: Annotated[float, Field(ge=0)] = Field(
        default=0.2,
        description="Collection stops once more attempts were discarded (unstable, non-finite) than this "
        "fraction of the planned episodes, rounded up.",
    )


class RolloutLoss(StrictModel):
    """A multi-step loss: the model fed its own predictions for a few steps during training."""

    horizon: PositiveInt = Field(description="Steps the model is rolled forward on its own predictions.")
    weight: PositiveFloat = Field(default=1.0, description="Weight of the mean rollout-step loss.")


class Training(StrictModel):
    """The NRD training recipe."""

    loss: Literal["huber", "mse"] = Field(default="huber", description="Per-element loss.")
    huber_delta: PositiveFloat = Field(default=1.0, description="Huber threshold in normalized units.")
    channel_weights: Literal["none", "equal_domain_combined_std", "explicit"] = Field(
        default="none", description="Per-channel loss weights."
    )
    explicit_weights: dict[str, PositiveFloat] = Field(
        default_factory=dict, description="Weight per state channel when channel_weights is 'explicit'."
    )
    domain_mix: dict[str, Fraction] = Field(
        default_factory=dict, description="Fixed fraction of each batch drawn from each regime; sums to 1."
    )
    batch_size: PositiveInt = Field(default=64, description="Windows per optimisation step.")
    epochs: PositiveInt = Field(default=10, description="Number of epochs.")
    batches_per_epoch: PositiveInt = Field(default=200, description="Optimisation steps per epoch.")
    lr: PositiveFloat = Field(default=3e-4, description="Peak learning rate.")
    lr_min: PositiveFloat = Field(default=3e-5, description="Learning rate at the end of the cosine decay.")
    warmup_steps: Annotated[int, Field(ge=0)] = Field(default=1000, description="Linear warm-up steps.")
    weight_decay: Annotated[float, Field(ge=0)] = Field(
        default=0.1, description="AdamW weight decay on >=2-D non-bias tensors."
    )
    betas: tuple[Fraction, Fraction] = Field(default=(0.9, 0.95), description="AdamW betas.")
    grad_clip: PositiveFloat = Field(default=1.0, description="Gradient-norm clip.")
    state_noise: Annotated[float, Field(ge=0)] = Field(
        default=0.0,
        description="Std of Gaussian noise added to every input state (normalized units) during training, "
        "with each target delta corrected by the noise, so the model learns to steer a perturbed state back "
        "to the data instead of drifting (autoregressive stability, e.g. at rest); 0: off.",
        exclude_if=lambda std: std == 0,  # off: not dumped, so older stage keys still hold
    )
    rollout_loss: RolloutLoss | None = Field(
        default=None,
        description="Also train on the model's own predictions: rolled forward `horizon` steps inside each "
        "window (gradients through the rollout), each step's loss against the recorded next states, "
        "weighted by `weight`; None: one-step teacher forcing only.",
        exclude_if=lambda r: r is None,
    )
    precision: Literal["fp32", "bf16"] = Field(default="fp32", description="Autocast precision.")
    compile: bool = Field(default=False, description="Wrap the model in torch.compile.")
    seed: int = Field(default=0, description="Seed of initialisation and window sampling.")


class Selection(StrictModel):
    """Checkpoint selection by open-loop rollout error."""

    metric: Literal["err_per_distance"] = Field(
        default="err_per_distance", description="Trajectory RMSE divided by mean ground-truth path length."
    )
    horizons_s: tuple[PositiveFloat, ...] = Field(
        default=(10.0,), min_length=1, description="Rollout horizons; the first one is scored."
    )
    balance: dict[str, Fraction] = Field(
        default_factory=dict, description="Weight of each regime in the score S; sums to 1."
    )
    episodes_per_regime: PositiveInt = Field(
        default=12, description="Held-out episodes rolled out per regime, round-robin over families."
    )
    min_distance_m: Annotated[float, Field(ge=0)] = Field(
        default=0.5, description="Guard: episodes whose ground-truth path is shorter are not scored."
    )
    trajectory: str | None = Field(
        default=None,
        description="Derived output whose x/y(/z) outputs are compared; default: the first with x and y.",
    )


class Transfer(StrictModel):
    """Closed-loop evaluation of the policy in the backend."""

    regimes: tuple[str, ...] = Field(
        default=(), description="Regimes evaluated; empty means every regime, held-out ones included."
    )
    references_per_regime: PositiveInt = Field(
        default=20, description="Evaluation references or goals per regime."
    )
    seed: int = Field(default=12345, description="Seed of the evaluation battery.")


class Refine(StrictModel):
    """`abstractor refine`: rounds of simulator episodes under the current policy, added to the NRD's data."""

    rounds: PositiveInt = Field(
        default=3, description="Rounds run by `abstractor refine` unless --rounds says."
    )
    episodes_per_regime: PositiveInt = Field(
        default=20, description="Simulator episodes per training regime per round (one per reference start)."
    )
    mix: Fraction = Field(
        default=0.5,
        description="Fraction of each regime's training windows drawn from the slices of earlier rounds.",
    )
    epochs: PositiveInt | None = Field(
        default=None, description="NRD epochs per round (default: training.epochs)."
    )
    finetune: bool = Field(
        default=True, description="Start each round's NRD from the previous round's; false: train it afresh."
    )
    lr: PositiveFloat | None = Field(
        default=None,
        description="Peak learning rate of each round's NRD training (default: training.lr); its cosine "
        "ends at the smaller of training.lr_min and this.",
    )
    warm_start: bool = Field(
        default=True,
        description="Start each round's policy from the previous round's (its learner's state); false: afresh.",
    )
    learner: dict[str, Any] = Field(
        default_factory=dict,
        description="Learner params merged over the spec's for each round's policy (e.g. {iterations: 100} "
        "for a warm-started round); checked by the learner plugin.",
    )
    noise: Annotated[float, Field(ge=0)] = Field(
        default=1.0,
        description="Scale of the learner's exploration noise in the simulator episodes (0: none).",
    )
    seed: int = Field(
        default=1000,
        description="Seed of the round's reference starts (round r: seed + r); never transfer.seed.",
    )


class SearchOption(StrictModel):
    """One option of an alternative: how a candidate that takes it differs from the spec."""

    drop: tuple[str, ...] = Field(
        default=(), description="State channels the option removes (e.g. q when it is integrated from q̇)."
    )
    overrides: dict[str, Any] = Field(
        default_factory=dict,
        description="dotted.key -> value, applied like `-o dotted.key=value` (e.g. a derived output that "
        "replaces the dropped channels).",
    )


class TransferMetric(StrictModel):
    """The closed-loop number a level-3 trial is ranked by, read from its `transfer.json`."""

    column: str = Field(description="Column of the battery's summary table, e.g. median_xy_rmse.")
    battery: str | None = Field(default=None, description="Transfer battery; default: the task's first.")
    groups: tuple[str, ...] = Field(
        default=(), description="Rows (e.g. regimes) averaged into the metric; empty means every row."
    )
    direction: Literal["minimize", "maximize"] = Field(
        default="minimize", description="Whether lower (an error) or higher (a success rate) is better."
    )


class Search(StrictModel):
    """The candidate space of `abstractor search` and how its trials are evaluated.

    A candidate keeps or drops each group, feeds the context or not, and takes one history length,
    one model size and one option of each alternative. A trial trains the candidate (level 1 one-step
    loss and level 2 open-loop score S come out of training), and only candidates whose S is within
    `level3_factor` of the best S so far climb to level 3 (policy learning in the NRD and transfer).
    """

    groups: dict[Identifier, tuple[str, ...]] = Field(
        default_factory=dict, description="Optional channel groups: each is kept or dropped as a whole."
    )
    min_groups_kept: Annotated[int, Field(ge=0)] = Field(
        default=0, description="Constraint: candidates keep at least this many of the optional groups."
    )
    max_state_dim: PositiveInt | None = Field(
        default=None, description="Constraint: candidates have at most this many state channels."
    )
    context: tuple[bool, ...] = Field(
        default=(True,), min_length=1, description="Whether the context code is fed to the model."
    )
    history: tuple[PositiveInt, ...] = Field(
        default=(),
        description="Candidate model context lengths (model.params.context: training window and rollout "
        "seed); empty keeps the model's.",
    )
    model_sizes: dict[Identifier, dict[str, Any]] = Field(
        default_factory=dict, description="Named overrides of the model params to choose from."
    )
    alternatives: dict[Identifier, dict[Identifier, SearchOption]] = Field(
        default_factory=dict,
        description="Named choices between ways to provide a quantity (e.g. q learned or integrated from "
        "q̇): option name -> what it changes; a candidate takes one option of each.",
    )
    training: dict[str, Any] = Field(
        default_factory=dict,
        description="Overrides of the training section for search trials and deletion tests (a cheaper "
        "budget, e.g. {epochs: 4}); the best spec is written with the spec's own training.",
    )
    max_level: Literal[2, 3] = Field(
        default=3, description="Highest level a trial climbs: 2 open-loop rollout, 3 closed-loop transfer."
    )
    level3_factor: Annotated[float, Field(ge=1)] = Field(
        default=1.5,
        description="Gate of level 3: a candidate learns a policy and transfers only if its score S is at "
        "most this factor times the best S of the study so far.",
    )
    transfer_metric: TransferMetric | None = Field(
        default=None, description="What level 3 is ranked by; required for level 3 to run."
    )
    level3_seeds: PositiveInt = Field(
        default=1,
        exclude_if=lambda seeds: seeds == 1,  # one: not dumped, so older search keys still hold
        description="Policies learned per level-3 candidate, with learner seeds seed, seed + 1, ...; its "
        "transfer metric is their mean (one PPO run is noisy: telling close candidates apart needs several).",
    )
    deletion_level: Literal[2, 3] = Field(
        default=2,
        description="Level of the deletion tests of the best candidate's groups (3 only when it reached 3).",
    )
    sampler: Literal["grid", "tpe", "nsga2", "random"] = Field(
        default="grid",
        description="grid: every feasible candidate once, the spec's own candidate first, then in a seeded "
        "order by trial number (exact with any number of workers); tpe / nsga2 / random: Optuna's samplers.",
    )
    seed: int = Field(default=0, description="Seed of the candidate order or of the sampler.")
    n_trials: PositiveInt = Field(
        default=20,
        description="Trials of the study in total, whatever the number of workers: each worker takes "
        "trials until the study holds this many (a retried stale trial counts once).",
    )
    storage: str | None = Field(
        default=None,
        description="Optuna storage URL (postgresql://user@host/db for many workers on many machines); "
        "default: an SQLite file in the search directory.",
    )
    heartbeat_s: PositiveInt = Field(default=30, description="Seconds between heartbeats of a running trial.")
    grace_s: PositiveInt | None = Field(
        default=None,
        description="A running trial without a heartbeat for this long is failed and retried (its worker "
        "died); default: three heartbeats.",
    )
    max_retry: Annotated[int, Field(ge=0)] = Field(
        default=2, description="Retries of a trial whose worker died, before it stays failed."
    )


class AbstractionSpec(StrictModel):
    """A robot abstraction: which signals are state, action and context, and how to learn it."""

    name: Identifier = Field(description="Name of the abstraction; names the run directory.")
    description: str = Field(default="", description="Free text.")
    extends: str | None = Field(
        default=None, description="Path of a base spec (relative to this file) that this one overrides."
    )
    backend: BackendSection = Field(description="The high-fidelity simulator the data comes from.")
    regimes: dict[Identifier, Regime] = Field(min_length=1, description="Operating regimes by name.")
    sample_dt: PositiveFloat = Field(description="Seconds between recorded samples and model steps.")
    state: tuple[Channel, ...] = Field(min_length=1, description="The recurrent state z, in order.")
    action: tuple[ActionChannel, ...] = Field(min_length=1, description="The action a, in order.")
    context: dict[Identifier, ContextVariable] = Field(
        default_factory=dict, description="Context variables c by name, in code order."
    )
    derived: dict[Identifier, DerivedSection] = Field(
        default_factory=dict, description="Analytic outputs y = G(z) by name."
    )
    collection: Collection | None = Field(default=None, description="Dataset collection.")
    model: ModelSection | None = Field(default=None, description="The NRD model.")
    training: Training = Field(default_factory=Training, description="How the NRD model is trained.")
    selection: Selection = Field(default_factory=Selection, description="Checkpoint selection.")
    task: TaskSection | None = Field(default=None, description="The RL task.")
    shield: ShieldSection | None = Field(default=None, description="A safety filter on actions.")
    learner: LearnerSection | None = Field(default=None, description="The policy learner.")
    transfer: Transfer = Field(default_factory=Transfer, description="Closed-loop transfer evaluation.")
    refine: Refine = Field(
        default_factory=Refine, description="On-policy refinement rounds (`abstractor refine`)."
    )
    search: Search | None = Field(default=None, description="Candidate abstractions for `abstractor search`.")
    profiles: dict[Identifier, dict[str, Any]] = Field(
        default_factory=dict,
        description="Named partial specs merged over this one on request (`--profile smoke`).",
    )

    def plugin_sections(self) -> list[tuple[tuple[str | int, ...], PluginSection]]:
        """Every plugin section with its field path."""
        sections: list[tuple[tuple[str | int, ...], PluginSection]] = [(("backend",), self.backend)]
        if self.collection is not None:
            sections.append((("collection", "excitation"), self.collection.excitation))
        sections += [(("derived", name), section) for name, section in self.derived.items()]
        for key in ("model", "task", "shield", "learner"):
            section = getattr(self, key)
            if section is not None:
                sections.append(((key,), section))
        return sections

    @property
    def training_regimes(self) -> tuple[str, ...]:
        """Regimes that are not held out, in declaration order."""
        return tuple(name for name, regime in self.regimes.items() if not regime.held_out)
