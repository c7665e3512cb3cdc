"""NRD ensembles: N members of any model plugin, trained on the same data from different seeds.

The ensemble predicts the members' mean; its disagreement (the members' spread of the predicted
normalized residual, RMS over state channels) says where the data did not pin the dynamics down.
Members are independent modules run one after another on the whole batch, so an ensemble costs its
members' FLOPs and a stack/mean more; each member streams (KV cache) or recomputes as it would alone.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

from abstractor.contracts.model import DynamicsModel, Streamer, StreamStep


def disagreement(outputs: torch.Tensor) -> torch.Tensor:
    """The members' spread: RMS over channels of the per-channel standard deviation across members.

    Args:
        outputs: Normalized residuals of every member. Shape: (members, ..., n_state).

    Returns:
        Shape: outputs.shape[1:-1].
    """
    return outputs.var(dim=0, correction=0).mean(dim=-1).sqrt()


class Ensemble(DynamicsModel):
    """Members of one architecture with their own weights; `forward` is their mean.

    Args:
        members: At least two models of the same plugin and dimensions.
    """

    def __init__(self, members: Sequence[DynamicsModel]) -> None:
        if len(members) < 2:
            raise ValueError("an ensemble needs at least two members")
        first = members[0]
        super().__init__(first.params, first.n_state, first.n_action, first.n_context)
        self.members = nn.ModuleList(members)

    @property
    def n_members(self) -> int:
        return len(self.members)

    def member(self, i: int) -> DynamicsModel:
        model = self.members[i]
        assert isinstance(model, DynamicsModel)
        return model

    @property
    def context_length(self) -> int:
        return self.member(0).context_length

    @property
    def receptive_field(self) -> int | None:
        return self.member(0).receptive_field

    def with_context(self, context: int) -> Ensemble | None:
        members = [self.member(i).with_context(context) for i in range(self.n_members)]
        if any(m is None for m in members):
            return None
        return Ensemble([m for m in members if m is not None])

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    def member_outputs(self, tokens: torch.Tensor) -> torch.Tensor:
        """Every member's prediction. tokens: (batch, time, token_dim) → (members, batch, time, n_state)."""
        return torch.stack([member(tokens) for member in self.members])

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        return self.member_outputs(tokens).mean(dim=0)

    def stream_step(self) -> EnsembleStreamStep | None:
        """Every member's `stream_step`, caches stacked along a leading member axis; None if one has none."""
        steps = [self.member(i).stream_step() for i in range(self.n_members)]
        if any(step is None for step in steps):
            return None
        return EnsembleStreamStep([step for step in steps if step is not None])


class EnsembleStreamStep(StreamStep):
    """The members' stream steps on caches stacked as (members, *member cache); returns the members' mean."""

    def __init__(self, members: Sequence[StreamStep]) -> None:
        super().__init__()
        self.members = nn.ModuleList(members)

    def cache_shape(self, batch: int) -> tuple[int, ...]:
        first: StreamStep = self.members[0]  # type: ignore[assignment]
        return (len(self.members), *first.cache_shape(batch))

    def forward(
        self,
        tokens: torch.Tensor,
        keys: torch.Tensor,
        values: torch.Tensor,
        pos: torch.Tensor,
        start: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        outs, new_keys, new_values = [], [], []
        for i, member in enumerate(self.members):
            out, k, v = member(tokens, keys[i], values[i], pos, start)
            outs.append(out)
            new_keys.append(k)
            new_values.append(v)
        return torch.stack(outs).mean(dim=0), torch.stack(new_keys), torch.stack(new_values)


class EnsembleStreamer(Streamer):
    """Steps every member's own streamer; returns the mean, or a chosen member per sequence.

    Attributes:
        member: Member driving each sequence, −1 for the mean (set it at a reset). Shape: (batch,).
        disagreement: The members' spread at the last step (`disagreement`). Shape: (batch,).
    """

    def __init__(self, members: Sequence[Streamer], device: torch.device) -> None:
        self.members = list(members)
        self.batch = self.members[0].batch
        self.member = torch.full((self.batch,), -1, dtype=torch.long, device=device)
        self.disagreement = torch.zeros(self.batch, device=device)

    def reset(self, ids: torch.Tensor, history: torch.Tensor) -> None:
        for streamer in self.members:
            streamer.reset(ids, history)
        self.disagreement[ids.to(self.disagreement.device)] = 0.0

    @torch.no_grad()
    def step(self, tokens: torch.Tensor) -> torch.Tensor:
        outputs = torch.stack([streamer.step(tokens) for streamer in self.members])
        self.disagreement.copy_(disagreement(outputs.float()))
        mean = outputs.mean(dim=0)
        index = self.member.clamp(min=0)[None, :, None].expand(1, -1, outputs.shape[-1])
        picked = outputs.gather(0, index)[0]
        return torch.where((self.member < 0)[:, None], mean, picked)
