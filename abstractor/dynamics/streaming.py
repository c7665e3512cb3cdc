"""Running a dynamics model one step at a time for a batch of sequences.

`make_streamer` picks the model's own exact streaming state (a KV cache) when it has one, and
otherwise `RecomputeStreamer`, which re-runs the model over each sequence's last k tokens every step —
the procedure of the NRD paper, kept as the reference. Recomputing over the model's receptive field
reproduces a full forward pass exactly; a shorter k (the paper's k = 16 on a model trained on longer
windows) is an approximation.
"""

from __future__ import annotations

from typing import Literal

import torch

from abstractor.contracts.model import DynamicsModel, Streamer
from abstractor.dynamics.ensemble import Ensemble, EnsembleStreamer
from abstractor.errors import UsageError

Mode = Literal["auto", "stream", "recompute"]


class RecomputeStreamer(Streamer):
    """Keeps each sequence's last `k` tokens and re-runs the model over them every step.

    Sequences restarted with fewer than k − 1 history tokens are fed, until they have k, as many
    tokens as the shortest history in the batch has (all sequences are run as one tensor).

    Args:
        model: Any dynamics model.
        batch: Number of sequences.
        k: Tokens fed per step, the current one included.
    """

    def __init__(self, model: DynamicsModel, batch: int, k: int) -> None:
        weight = next(model.parameters(), torch.zeros(()))
        self.model, self.batch, self.k = model, batch, k
        self.tokens = torch.zeros(batch, k, model.token_dim, device=weight.device, dtype=weight.dtype)
        self.shortest = 0  # fewest history tokens any sequence holds (a host-side count: no device sync)

    @torch.no_grad()
    def reset(self, ids: torch.Tensor, history: torch.Tensor) -> None:
        keep = min(history.shape[1], self.k - 1)
        ids = ids.to(self.tokens.device)
        self.tokens[ids] = 0.0
        if keep:
            self.tokens[ids, self.k - keep :] = history[:, -keep:].to(self.tokens.dtype)
        self.shortest = keep if len(ids) == self.batch else min(self.shortest, keep)

    @torch.no_grad()
    def step(self, tokens: torch.Tensor) -> torch.Tensor:
        # Shift in place (rsl-rl steps under inference mode: buffers must not be replaced).
        self.tokens[:, :-1] = self.tokens[:, 1:].clone()
        self.tokens[:, -1] = tokens.to(self.tokens.dtype)
        fed = min(self.shortest + 1, self.k)
        self.shortest = min(self.shortest + 1, self.k - 1)
        return self.model(self.tokens[:, self.k - fed :])[:, -1]


def make_streamer(
    model: DynamicsModel, batch: int, mode: Mode = "auto", k: int | None = None, cuda_graph: bool = False
) -> Streamer:
    """A streamer for `batch` sequences.

    Args:
        mode: "stream" (the model's KV cache; an error if it has none), "recompute" (the last k tokens),
            or "auto": stream when the model can and no k is asked for, else recompute.
        k: Tokens recomputed per step; default the model's receptive field (exact), or its training
            window when the receptive field is unbounded.
        cuda_graph: Replay the streaming step as one CUDA graph (a model on a CUDA device).

    Raises:
        UsageError: streaming was asked of a model that cannot stream.
    """
    if isinstance(model, Ensemble):  # every member as it would run alone
        weight = next(model.parameters())
        members = [make_streamer(model.member(i), batch, mode, k, cuda_graph) for i in range(model.n_members)]
        return EnsembleStreamer(members, weight.device)
    if mode != "recompute" and k is None:
        streamer = model.streamer(batch)
        if streamer is not None:
            weight = next(model.parameters())
            if cuda_graph and weight.device.type == "cuda":
                return CudaGraphStreamer(streamer, model.token_dim, weight.device)
            return streamer
        if mode == "stream":
            raise UsageError(
                f"model {type(model).__name__} cannot stream (a causal_transformer streams with "
                f"position: rope and a window); use recompute"
            )
    if mode == "stream":
        raise UsageError("streaming runs the model's own window; do not also ask for a recompute context")
    # Beyond the receptive field more tokens change nothing; an unbounded model was trained on its window.
    bound = model.receptive_field or model.context_length
    return RecomputeStreamer(model, batch, min(k or bound, bound))


class CudaGraphStreamer(Streamer):
    """Replays one captured CUDA graph of an inner streamer's step (which must not sync with the host).

    The inner streamer's state lives in fixed device buffers that its `reset` updates in place, so
    resets run eagerly between replays. Construction runs three warm-up steps and then restarts every
    sequence with an empty history.

    Args:
        inner: A streamer with a capturable step (`TransformerStreamer`).
        token_dim: Width of a token.
    """

    def __init__(self, inner: Streamer, token_dim: int, device: torch.device) -> None:
        self.inner, self.batch = inner, inner.batch
        if hasattr(inner, "graph_safe"):
            inner.graph_safe = True  # index its cache from the device step counter
        self.tokens = torch.zeros(inner.batch, token_dim, device=device)
        ids = torch.arange(inner.batch, device=device)
        side = torch.cuda.Stream(device)
        side.wait_stream(torch.cuda.current_stream(device))
        with torch.cuda.stream(side), torch.no_grad():
            for _ in range(3):
                inner.step(self.tokens)
        torch.cuda.current_stream(device).wait_stream(side)
        self.graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(self.graph), torch.no_grad():
            self.out = inner.step(self.tokens)
        inner.reset(ids, self.tokens[:, None][:, :0])  # (B, 0, token_dim): forget the warm-up

    def reset(self, ids: torch.Tensor, history: torch.Tensor) -> None:
        self.inner.reset(ids, history)

    def step(self, tokens: torch.Tensor) -> torch.Tensor:
        self.tokens.copy_(tokens)
        self.graph.replay()
        return self.out
