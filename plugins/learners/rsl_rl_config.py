"""The params of the `rsl_rl.ppo` learner and the rsl-rl 5.x runner config they make.

`RslRlPPOParams` is what a spec's `learner.params` is validated by; `train_cfg` turns it into the
`OnPolicyRunner` config (PPO's kwargs, a Gaussian MLP actor and an MLP critic), for training and for
rebuilding an actor from a checkpoint.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field

Activation = Literal[
    "elu", "selu", "relu", "crelu", "lrelu", "tanh", "sigmoid", "softplus", "gelu", "swish", "mish"
]
Width = Annotated[int, Field(ge=1)]


class RslRlPPOParams(BaseModel):
    """Params of `rsl_rl.ppo`; the defaults are the paper's HMMWV tracking settings."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    iterations: int = Field(
        default=300, ge=1, description="Target number of PPO iterations (rollout + update) of the run."
    )
    num_steps_per_env: int = Field(default=64, ge=1, description="Environment steps per env per rollout.")
    learning_rate: float = Field(default=3e-4, gt=0, description="Initial Adam learning rate.")
    schedule: Literal["adaptive", "fixed"] = Field(
        default="adaptive",
        description="'adaptive': scale the learning rate by 1.5 to keep the KL near desired_kl; 'fixed': keep it.",
    )
    desired_kl: float = Field(
        default=0.01, gt=0, description="Target policy KL per update of the adaptive schedule."
    )
    clip_param: float = Field(default=0.2, gt=0, description="PPO ratio clip (also the value-loss clip).")
    entropy_coef: float = Field(default=0.003, ge=0, description="Weight of the entropy bonus.")
    gamma: float = Field(default=0.99, ge=0, le=1, description="Discount factor per policy step.")
    lam: float = Field(default=0.95, ge=0, le=1, description="GAE λ.")
    num_learning_epochs: int = Field(default=5, ge=1, description="Passes over each rollout per update.")
    num_mini_batches: int = Field(default=8, ge=1, description="Mini-batches each rollout is split into.")
    max_grad_norm: float = Field(default=1.0, gt=0, description="Gradient-norm clip of actor and critic.")
    value_loss_coef: float = Field(default=1.0, ge=0, description="Weight of the value loss.")
    actor_hidden: list[Width] = Field(
        default_factory=lambda: [512, 256, 128], min_length=1, description="Hidden widths of the actor MLP."
    )
    critic_hidden: list[Width] = Field(
        default_factory=lambda: [512, 256, 128], min_length=1, description="Hidden widths of the critic MLP."
    )
    activation: Activation = Field(default="elu", description="Activation of both MLPs (rsl-rl's names).")
    init_noise_std: float = Field(
        default=0.7, gt=0, description="Initial std of the Gaussian policy (learned, state-independent)."
    )
    empirical_normalization: bool = Field(
        default=True,
        description="Normalise actor and critic inputs by running mean/std; exported policies include it.",
    )
    save_interval: int = Field(default=50, ge=1, description="Save model_<it>.pt every this many iterations.")
    seed: int = Field(default=0, ge=0, description="Torch seed of network init and action noise.")


def train_cfg(params: RslRlPPOParams, obs_groups: dict[str, list[str]]) -> dict[str, Any]:
    """The rsl-rl 5.x `OnPolicyRunner` config of `params`.

    Args:
        params: This plugin's params.
        obs_groups: Observation sets to observation groups, e.g. {"actor": ["policy"], "critic": ["policy"]}.

    Returns:
        A fresh dict (the runner mutates it) with the runner keys, "algorithm" (PPO's kwargs),
        "actor" (an MLPModel with a Gaussian head) and "critic" (an MLPModel).
    """
    p = params
    return {
        "num_steps_per_env": p.num_steps_per_env,
        "save_interval": p.save_interval,
        "obs_groups": {name: list(groups) for name, groups in obs_groups.items()},
        "logger": "tensorboard",
        "check_for_nan": True,
        "algorithm": {
            "class_name": "rsl_rl.algorithms:PPO",
            "num_learning_epochs": p.num_learning_epochs,
            "num_mini_batches": p.num_mini_batches,
            "clip_param": p.clip_param,
            "gamma": p.gamma,
            "lam": p.lam,
            "value_loss_coef": p.value_loss_coef,
            "entropy_coef": p.entropy_coef,
            "learning_rate": p.learning_rate,
            "max_grad_norm": p.max_grad_norm,
            "optimizer": "adam",
            "use_clipped_value_loss": True,
            "schedule": p.schedule,
            "desired_kl": p.desired_kl,
            "normalize_advantage_per_mini_batch": False,
        },
        "actor": {
            "class_name": "rsl_rl.models:MLPModel",
            "hidden_dims": list(p.actor_hidden),
            "activation": p.activation,
            "obs_normalization": p.empirical_normalization,
            "distribution_cfg": {
                "class_name": "rsl_rl.modules:GaussianDistribution",
                "init_std": p.init_noise_std,
                "std_type": "scalar",
            },
        },
        "critic": {
            "class_name": "rsl_rl.models:MLPModel",
            "hidden_dims": list(p.critic_hidden),
            "activation": p.activation,
            "obs_normalization": p.empirical_normalization,
        },
    }
