"""`NRDProvider`: the frozen NRD model as the dynamics of thousands of envs in one batch."""

from __future__ import annotations

from collections.abc import Mapping

import torch

from abstractor.contracts.derived import Derived
from abstractor.contracts.model import DynamicsModel
from abstractor.dynamics.projection import Normalization, Projection
from abstractor.env.provider import Layout, Provider, WarmStart


class NRDProvider(Provider):
    """Streams each env's last `context` tokens through the frozen model; ẑ_{t+1} = ẑ_t + Δẑ_t.

    Args:
        model: The frozen model.
        projection: Channel names and context codes of the model.
        normalization: Its normalization statistics.
        derived: Derived plugins by entry name, with the state/action columns of their inputs.
        regimes: Regime names; `WarmStart.regime` indexes them.
        num_envs: Batch size.
        dt: Seconds per model step.
        context: Tokens fed per step (the paper's k=16); defaults to the model's context length.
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
    ) -> None:
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)
        self.num_envs = num_envs
        self.k = min(context or model.context_length, model.context_length)
        self.layout = Layout(projection.state_names, projection.action_names,
                             {name: plugin.outputs() for name, (plugin, _) in derived.items()}, regimes)  # fmt: skip
        stats = {k: torch.from_numpy(v).to(self.device) for k, v in normalization.arrays().items()}
        self.stats = stats
        self.codes = torch.tensor([projection.context_codes[r] for r in regimes], dtype=torch.float32,
                                  device=self.device).reshape(len(regimes), projection.n_context)  # fmt: skip
        self.plugins = dict(derived)
        n, m = projection.n_state, projection.n_action
        self.z_hist = torch.zeros(num_envs, self.k, n, device=self.device)
        self.a_hist = torch.zeros(num_envs, self.k, m, device=self.device)
        self.z = torch.zeros(num_envs, n, device=self.device)
        self.regime = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.failed = torch.zeros(num_envs, dtype=torch.bool, device=self.device)
        self.derived = {
            name: torch.zeros(num_envs, len(p.outputs()), device=self.device)
            for name, (p, _) in derived.items()
        }
        for name, (plugin, _) in self.plugins.items():
            plugin.reset(self.derived[name].clone())
        self.dt = dt

    def reset(self, env_ids: torch.Tensor, warm: WarmStart) -> None:
        self.z_hist[env_ids] = warm.z[:, -self.k :].to(self.device, self.z_hist.dtype)
        self.a_hist[env_ids] = warm.a[:, -self.k :].to(self.device, self.a_hist.dtype)
        self.z[env_ids] = warm.z[:, -1].to(self.device, self.z.dtype)
        self.regime[env_ids] = warm.regime.to(self.device)
        self.failed[env_ids] = False
        for name, (plugin, _) in self.plugins.items():
            values = self.derived[name]
            values[env_ids] = warm.derived[name].to(self.device, values.dtype)
            plugin.reset(values.clone())

    @torch.no_grad()
    def step(self, action: torch.Tensor) -> None:
        s = self.stats
        self.a_hist[:, -1] = action
        zn = (self.z_hist - s["state_mean"]) / s["state_std"]
        an = (self.a_hist - s["action_mean"]) / s["action_std"]
        code = self.codes[self.regime][:, None, :].expand(-1, self.k, -1)
        delta = self.model(torch.cat([zn, an, code], dim=-1))[:, -1] * s["delta_std"] + s["delta_mean"]
        z_next = self.z_hist[:, -1] + delta
        bad = ~torch.isfinite(z_next).all(dim=1)
        self.failed |= bad
        z_next = torch.where(bad[:, None], self.z_hist[:, -1], z_next)
        # Shift the history in place (rsl-rl steps under inference mode: buffers must not be replaced).
        self.z_hist[:, :-1] = self.z_hist[:, 1:].clone()
        self.a_hist[:, :-1] = self.a_hist[:, 1:].clone()
        self.z_hist[:, -1] = z_next
        self.z.copy_(z_next)
        channels = torch.cat([z_next, action], dim=-1)
        for name, (plugin, columns) in self.plugins.items():
            self.derived[name].copy_(plugin.step(channels[:, columns].to(self.derived[name].dtype)))
