"""Streaming of the `causal_transformer`: its exact one-token-per-step inference with a KV cache.

`TransformerStreamer` keeps each layer's cache of rotated keys and values in a ring (slot-major for
short windows, batch-major for longer ones) and runs one token per step through the blocks;
`TransformerStreamStep` is the same step as a pure function of its caches, for ONNX export.
`CausalTransformer.streamer` and `CausalTransformer.stream_step` make them for a rotary, banded model.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import nn
from torch.nn import functional as F

from abstractor.contracts.model import Streamer, StreamStep
from plugins.models.transformer import apply_rope

if TYPE_CHECKING:
    from plugins.models.transformer import Block, CausalTransformer


SLOT_MAJOR_MAX = 12
"""Longest window streamed from a slot-major cache (measured crossover on a 2-core AVX-512 CPU)."""


class TransformerStreamer(Streamer):
    """Exact one-token-per-step inference for a rotary, banded `CausalTransformer`.

    All sequences advance in lockstep under one step counter t (a device tensor, so a step never
    synchronises with the host and can be captured in a CUDA graph); slot t mod ring of each layer's
    cache holds the rotated key and the value of position t. A sequence restarted at step t from h
    history tokens owns positions t-h..t-1 (its prefix is run once through the full forward pass) and
    attends to no slot older than its restart. Caches are kept in the model's device and dtype.

    Two cache layouts, picked by the window (the attention of one query against a few cached keys
    costs more than all the GEMMs of a small model, so its layout matters):

    - windows up to `SLOT_MAJOR_MAX` slots: slot-major, (layer, slot, batch, head, dim), exactly
      `window` slots. A step writes one contiguous slab per layer and attends by a broadcast multiply
      and reduce over the slots: on the CPU half the cost of batch·heads tiny matmuls at window 8.
    - longer windows: batch-major, (layer, batch, head, slot, dim), `window` rounded up to a multiple
      of 16 slots with the extra slots masked (rows of 16 keep the softmax and the small batched
      matmuls on the CPU's vector path); the matmuls cost the same up to 32 slots and the broadcast
      would grow with the window.

    With `graph_safe` the slot is indexed from the device counter (for CUDA-graph capture); otherwise
    from a host copy of it, which is cheaper on the CPU.

    Args:
        model: A model with `position: rope` and a `window`.
        batch: Number of sequences.
    """

    def __init__(self, model: CausalTransformer, batch: int) -> None:
        p = model.params
        assert p.position == "rope" and p.window is not None
        weight = model.embed.weight
        device = weight.device
        self.model, self.batch = model, batch
        self.window, self.heads, self.head_dim = p.window, p.n_head, p.n_embd // p.n_head
        self.receptive = model.receptive_field or 1
        self.slot_major = p.window <= SLOT_MAJOR_MAX
        if self.slot_major:
            self.ring = p.window
            shape: tuple[int, ...] = (p.n_layer, self.ring, batch, p.n_head, self.head_dim)
        else:
            self.ring = -(-p.window // 16) * 16
            shape = (p.n_layer, batch, p.n_head, self.ring, self.head_dim)
        self.keys = torch.zeros(shape, device=device, dtype=weight.dtype)
        self.values = torch.zeros_like(self.keys)
        self.start = torch.zeros(batch, dtype=torch.long, device=device)
        self.slots = torch.arange(self.ring, device=device)
        self.pos = torch.zeros((), dtype=torch.long, device=device)  # the step counter t
        self.t = 0  # its host copy
        self.graph_safe = False
        # Per-row factor of the rotated q/k weights: 1/sqrt(D) on the query rows, 1 on the key rows.
        self.qk_scale = torch.tensor([self.head_dim**-0.5, 1.0], device=device, dtype=weight.dtype)
        self.qk_scale = self.qk_scale.view(2, 1, 1, 1)
        self.inv_freq = p.rope_base ** (
            -torch.arange(0, self.head_dim, 2, device=device, dtype=torch.float64) / self.head_dim
        )

    @torch.no_grad()
    def reset(self, ids: torch.Tensor, history: torch.Tensor) -> None:
        ids = ids.to(self.start.device)
        if len(ids) == self.batch and bool(
            (ids.sort().values == torch.arange(self.batch, device=ids.device)).all()
        ):
            # Every sequence restarts: the step counter restarts too, so a restart of all of them
            # computes exactly what a fresh streamer would (rotary angles of the same positions).
            self.pos.zero_()
            self.t = 0
        keep = min(history.shape[1], self.receptive - 1)
        batch_dim = 2 if self.slot_major else 1
        self.keys.index_fill_(batch_dim, ids, 0.0)
        self.values.index_fill_(batch_dim, ids, 0.0)
        self.start[ids] = self.pos - keep
        if keep == 0 or len(ids) == 0:
            return
        kv: list[tuple[torch.Tensor, torch.Tensor]] = []
        self.model(history[:, -keep:].to(self.keys.dtype), start=self.pos - keep, kv=kv)
        stored = min(keep, self.window - 1)
        offsets = torch.arange(-stored, 0, device=ids.device)
        slots = torch.remainder(self.pos + offsets, self.ring)
        for layer, (k, v) in enumerate(kv):  # (n, H, keep, D)
            if self.slot_major:  # indexed by (slots, ids) the cache takes (stored, n, H, D)
                self.keys[layer][slots[:, None], ids[None, :]] = k[:, :, -stored:].permute(2, 0, 1, 3)
                self.values[layer][slots[:, None], ids[None, :]] = v[:, :, -stored:].permute(2, 0, 1, 3)
            else:  # advanced indices (ids, slots) around a slice put their dims first: (n, stored, H, D)
                self.keys[layer][ids[:, None], :, slots[None, :]] = k[:, :, -stored:].transpose(1, 2)
                self.values[layer][ids[:, None], :, slots[None, :]] = v[:, :, -stored:].transpose(1, 2)

    @torch.no_grad()
    def step(self, tokens: torch.Tensor) -> torch.Tensor:
        m, t = self.model, self.pos
        batch, width = tokens.shape[0], m.params.n_embd
        angles = t.to(torch.float64) * self.inv_freq  # (head_dim/2,)
        cos, sin = angles.cos().to(self.keys.dtype), angles.sin().to(self.keys.dtype)
        slot = torch.remainder(t, self.ring).reshape(1)
        held = t - torch.remainder(t - self.slots, self.ring)  # position in each slot after this write
        valid = (held[None, :] >= self.start[:, None]) & (held > t - self.window)[None, :]  # (B, ring)
        bias = torch.zeros(valid.shape, dtype=self.keys.dtype, device=valid.device)
        bias = bias.masked_fill_(~valid, float("-inf"))
        # (ring, B, 1) against slot-major caches, (B, 1, 1, ring) against batch-major ones.
        bias = bias.t()[:, :, None] if self.slot_major else bias[:, None, None, :]
        x = m.embed(tokens.to(self.keys.dtype))  # (B, n_embd)
        blocks: list[Block] = list(m.blocks)  # type: ignore[arg-type]
        for layer, block in enumerate(blocks):
            # The rotation of position t and the 1/sqrt(D) scale go into the q/k rows of the weight
            # (a few thousand numbers) instead of into 2·B·n_embd activations.
            weight, bias_qkv = self._rotated_qkv(block.attn.qkv, cos, sin)
            qkv = F.linear(block.ln_attn(x), weight, bias_qkv).view(batch, 3, self.heads, self.head_dim)
            y = self._attend(layer, qkv, slot, bias)  # (B, H, D)
            x = _linear_residual(x, y.reshape(batch, width), block.attn.proj)
            x = _linear_residual(x, F.gelu(block.mlp.up(block.ln_mlp(x))), block.mlp.down)
        self.pos.add_(1)
        self.t += 1
        return m.head(m.ln_final(x))  # (B, n_state)

    def _attend(self, layer: int, qkv: torch.Tensor, slot: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
        """Write this step's key and value into `layer`'s cache; the query's attention, (B, H, D)."""
        keys, values = self.keys[layer], self.values[layer]
        if self.slot_major:  # (ring, B, H, D)
            if self.graph_safe:
                keys.index_copy_(0, slot, qkv[None, :, 1])
                values.index_copy_(0, slot, qkv[None, :, 2])
            else:
                keys[self.t % self.ring] = qkv[:, 1]
                values[self.t % self.ring] = qkv[:, 2]
            scores = torch.linalg.vecdot(keys, qkv[:, 0], dim=-1) + bias  # (ring, B, H)
            return (scores.softmax(dim=0)[..., None] * values).sum(dim=0)
        # (B, H, ring, D)
        if self.graph_safe:
            keys.index_copy_(2, slot, qkv[:, 1, :, None])
            values.index_copy_(2, slot, qkv[:, 2, :, None])
        else:
            keys[:, :, self.t % self.ring] = qkv[:, 1]
            values[:, :, self.t % self.ring] = qkv[:, 2]
        # One query per head against the cached keys (batched matmuls; no copies of the cache).
        scores = torch.matmul(qkv[:, 0, :, None, :], keys.transpose(-1, -2)) + bias  # (B, H, 1, ring)
        return (scores.softmax(dim=-1) @ values)[:, :, 0]

    def _rotated_qkv(
        self, qkv: nn.Linear, cos: torch.Tensor, sin: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """The qkv projection with the query rows rotated and scaled, the key rows rotated."""
        width = qkv.in_features
        rows = qkv.weight[: 2 * width].view(2, self.heads, self.head_dim, width)
        rotated = apply_rope(rows.transpose(-1, -2), cos, sin).transpose(-1, -2)  # (2, H, D, width)
        rotated = rotated * self.qk_scale
        weight = torch.cat([rotated.reshape(2 * width, width), qkv.weight[2 * width :]])
        if qkv.bias is None:
            return weight, None
        b = apply_rope(qkv.bias[: 2 * width].view(2, self.heads, self.head_dim), cos, sin)
        b = b * self.qk_scale[..., 0]
        return weight, torch.cat([b.reshape(-1), qkv.bias[2 * width :]])


class TransformerStreamStep(StreamStep):
    """`TransformerStreamer`'s step with the caches as inputs and outputs, in plain tensor operations.

    Each layer's cache holds the rotated keys and the values of the last `window` steps, oldest first:
    after the step at counter t, slot j holds position t − (window − 1) + j. A step shifts the cache by
    one slot and appends the new key and value, so it exports to a fixed-shape graph (ONNX) without
    ring indices. Rotary angles come from the counter in float64, as in `TransformerStreamer`.

    Args:
        model: A model with `position: rope` and a `window`.
    """

    inv_freq: torch.Tensor
    lags: torch.Tensor

    def __init__(self, model: CausalTransformer) -> None:
        super().__init__()
        p = model.params
        assert p.position == "rope" and p.window is not None
        self.model = model
        self.layers, self.window, self.heads, self.head_dim = (
            p.n_layer,
            p.window,
            p.n_head,
            p.n_embd // p.n_head,
        )
        device = model.embed.weight.device
        inv_freq = p.rope_base ** (-torch.arange(0, self.head_dim, 2, dtype=torch.float64) / self.head_dim)
        self.register_buffer("inv_freq", inv_freq.to(device), persistent=False)
        self.register_buffer("lags", torch.arange(p.window - 1, -1, -1, device=device), persistent=False)

    def cache_shape(self, batch: int) -> tuple[int, ...]:
        """(n_layer, batch, n_head, window, head_dim)."""
        return (self.layers, batch, self.heads, self.window, self.head_dim)

    def forward(
        self,
        tokens: torch.Tensor,
        keys: torch.Tensor,
        values: torch.Tensor,
        pos: torch.Tensor,
        start: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        m = self.model
        batch, width = tokens.shape[0], m.params.n_embd
        angles = pos.to(torch.float64)[:, None] * self.inv_freq  # (1, head_dim/2)
        cos, sin = angles.cos().to(keys.dtype), angles.sin().to(keys.dtype)
        held = pos - self.lags  # (window,): the position in each slot after this step's write
        valid = held[None, :] >= start[:, None]  # (B, window)
        zero = torch.zeros((), dtype=keys.dtype, device=keys.device)
        bias = torch.where(valid, zero, torch.full_like(zero, float("-inf")))[
            :, None, None, :
        ]  # (B, 1, 1, W)
        held_valid = valid[:, None, :, None]  # stale slots are zeroed, so a non-finite old entry cannot leak
        x = m.embed(tokens.to(keys.dtype))  # (B, n_embd)
        new_keys, new_values = [], []
        blocks: list[Block] = list(m.blocks)  # type: ignore[arg-type]
        for layer, block in enumerate(blocks):
            q, k, v = block.attn.qkv(block.ln_attn(x)).split(width, dim=1)
            q, k, v = (t.reshape(batch, self.heads, 1, self.head_dim) for t in (q, k, v))  # (B, H, 1, D)
            q, k = apply_rope(q, cos, sin), apply_rope(k, cos, sin)
            cached_k = torch.where(
                held_valid, torch.cat([keys[layer][:, :, 1:], k], dim=2), zero
            )  # (B, H, W, D)
            cached_v = torch.where(held_valid, torch.cat([values[layer][:, :, 1:], v], dim=2), zero)
            scores = torch.matmul(q, cached_k.transpose(-1, -2)) * self.head_dim**-0.5 + bias  # (B, H, 1, W)
            y = torch.matmul(scores.softmax(dim=-1), cached_v).reshape(batch, width)
            x = x + block.attn.proj(y)
            x = x + block.mlp(block.ln_mlp(x))
            new_keys.append(cached_k)
            new_values.append(cached_v)
        return m.head(m.ln_final(x)), torch.stack(new_keys), torch.stack(new_values)


def _linear_residual(x: torch.Tensor, h: torch.Tensor, linear: nn.Linear) -> torch.Tensor:
    """x + linear(h) as one GEMM with accumulation."""
    out = torch.addmm(x, h, linear.weight.t())
    return out if linear.bias is None else out + linear.bias
