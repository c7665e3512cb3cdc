"""`NRDProvider`: the frozen NRD model as the dynamics of thousands of envs in one batch."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

import torch

from abstractor.contracts.derived import Derived
from abstractor.contracts.model import DynamicsModel
from abstractor.dynamics.ensemble import Ensemble, EnsembleStreamer
from abstractor.dynamics.projection import Normalization, Projection
from abstractor.dynamics.streaming import Mode, make_streamer
from abstractor.env.derived_chain import step_derived
from abstractor.env.provider import Layout, Provider, WarmStart


class NRDProvider(Provider):
    """The frozen model as the dynamics of every env in one batch; ẑ_{t+1} = ẑ_t + Δẑ_t.

    By default the model streams (one token per step from a KV cache, exact); a model that cannot
    stream, or an explicit `context`, re-runs the last k tokens every step (the paper's procedure).

    `diverged` flags the envs whose predicted state, before the clamp to the spec's bounds, was
    non-finite or beyond a bound by more than the channel's one-step delta std, since it was last
    cleared (`TaskEnv` clears it every policy step).

    With an ensemble (`abstractor.dynamics.ensemble.Ensemble`), `disagreement` holds each env's
    members' spread of the predicted normalized Δz at the last model step (zeros for a single model;
    also `signal("nrd.disagreement")`), and `member` picks what drives an env: the members' mean, or
    one member drawn per env at each reset ("random", as RWM-U does).

    Args:
        model: The frozen model.
        projection: Channel names and context codes of the model.
        normalization: Its normalization statistics.
        derived: Derived plugins by entry name, with the state/action columns of their inputs.
        regimes: Regime names; `WarmStart.regime` indexes them.
        num_envs: Batch size.
        dt: Seconds per model step.
        context: Tokens recomputed per step (the paper's k=16); None streams when the model can.
        mode: "auto", "stream" or "recompute" (see `abstractor.dynamics.streaming.make_streamer`).
        member: "mean" or "random" (an ensemble's member per env, drawn at each reset).
        seed: Seeds the member draws.
    """

    def __init__(
        self,
        model: DynamicsModel,
        projection: Projection,
        normalization: Normalization,
        derived: Mapping[str, tuple[Derived, list[int]]],
        regimes: tuple[str, ...],
        num_envs: int,
        dt: float,
        context: int | None = None,
        device: str | torch.device = "cpu",
        mode: Mode = "auto",
        member: Literal["mean", "random"] = "mean",
        seed: int = 0,
    ) -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.num_envs = num_envs
        self.streamer = make_streamer(self.model, num_envs, mode, context)
        self.members = self.model.n_members if isinstance(self.model, Ensemble) else 1
        self.member = member
        self.generator = torch.Generator(device="cpu").manual_seed(seed)
        self.disagreement = torch.zeros(num_envs, device=self.device)
        self.layout = Layout(projection.state_names, projection.action_names,
                             {name: plugin.outputs() for name, (plugin, _) in derived.items()}, regimes)  # fmt: skip
        self.stats = {k: torch.from_numpy(v).to(self.device) for k, v in normalization.arrays().items()}
        self.codes = torch.tensor([projection.context_codes[r] for r in regimes], dtype=torch.float32,
                                  device=self.device).reshape(len(regimes), projection.n_context)  # fmt: skip
        self.plugins = dict(derived)
        n = projection.n_state
        self.bounds = projection.state_bounds(self.device)
        self.projection = projection
        self.z = torch.zeros(num_envs, n, device=self.device)
        self.regime = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.failed = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self.ended = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self.diverged = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self.derived = {
            name: torch.zeros(num_envs, len(p.outputs()), device=self.device)
            for name, (p, _) in derived.items()
        }
        for name, (plugin, _) in self.plugins.items():
            plugin.reset(self.derived[name].clone())
        self.dt = dt

    def tokens(self, z: torch.Tensor, a: torch.Tensor, regime: torch.Tensor) -> torch.Tensor:
        """Normalized tokens [z, a, c]. z: (..., n_state), a: (..., n_action), regime: leading dims of z[..., 0]."""
        s = self.stats
        code = self.codes[regime]
        if z.dim() == 3:
            code = code[:, None, :].expand(-1, z.shape[1], -1)
        zn = (z - s["state_mean"]) / s["state_std"]
        an = (a - s["action_mean"]) / s["action_std"]
        return torch.cat([zn, an, code], dim=-1)

    def reset(self, env_ids: torch.Tensor, warm: WarmStart) -> None:
        env_ids = env_ids.to(self.device)
        z = warm.z.to(self.device, self.z.dtype)
        a = warm.a.to(self.device, self.z.dtype)
        regime = warm.regime.to(self.device)
        self.streamer.reset(env_ids, self.tokens(z[:, :-1], a[:, :-1], regime))
        self.z[env_ids] = z[:, -1]
        self.regime[env_ids] = regime
        self.failed[env_ids] = False
        self.disagreement[env_ids] = 0.0
        if isinstance(self.streamer, EnsembleStreamer) and self.member == "random":
            draw = torch.randint(0, self.members, (len(env_ids),), generator=self.generator)
            self.streamer.member[env_ids] = draw.to(self.device)
        for name, (plugin, _) in self.plugins.items():
            values = self.derived[name]
            values[env_ids] = warm.derived[name].to(self.device, values.dtype)
            plugin.reset(values.clone())

    @torch.no_grad()
    def step(self, action: torch.Tensor) -> None:
        s = self.stats
        out = self.streamer.step(self.tokens(self.z, action, self.regime)).to(self.z.dtype)
        if isinstance(self.streamer, EnsembleStreamer):
            self.disagreement.copy_(self.streamer.disagreement)
        z_next = self.z + out * s["delta_std"] + s["delta_mean"]
        z_next = self.projection.integrate(self.z, z_next, self.dt)  # channels integrated, not learned
        outside = ~torch.isfinite(z_next).all(dim=1)
        if self.bounds is not None:  # the spec's physical state bounds
            low, high = self.bounds
            # Beyond a bound by more than one typical step: not the jitter of a state resting on it.
            step = self.stats["delta_std"]
            outside |= ((z_next < low - step) | (z_next > high + step)).any(dim=1)
            z_next = torch.clamp(z_next, low, high)
        self.diverged |= outside
        bad = ~torch.isfinite(z_next).all(dim=1)
        self.failed |= bad
        # In place: rsl-rl steps under inference mode, so buffers must not be replaced.
        self.z.copy_(torch.where(bad[:, None], self.z, z_next))
        channels = torch.cat([self.z, action], dim=-1)
        dtypes = {name: buffer.dtype for name, buffer in self.derived.items()}
        for name, value in step_derived(self.plugins, channels, dtypes).items():
            self.derived[name].copy_(value)

    def signal(self, name: str) -> torch.Tensor | None:
        """ "nrd.disagreement": the ensemble members' spread at the last model step; None otherwise."""
        return self.disagreement if name == "nrd.disagreement" else None
