"""A GPT-style causal transformer over tokens [z, a, c], the NRD model.

Read top to bottom: rotary position tables, the causal self-attention (full or banded), the 4x GELU
MLP, the pre-LayerNorm block, and the model that stacks them between a token embedding and a
Linear → GELU → Linear head. The output at position t is the normalized residual Δz_t, which depends
only on tokens 0..t. With `position: rope` the model sees only relative positions, so it also runs
on sequences longer than `context`; with `position: learned` the sequence is at most `context` long.

Streaming (`position: rope` with a `window`): each sequence keeps a per-layer cache of the keys and
values of its last `window` tokens, and a step runs one token through the blocks. Rotary positions are
absolute step counters computed in float64, so a cached key keeps the rotation of the position it was
written at and attention sees only the relative lag, exactly as in a full banded forward pass over the
whole sequence. Training on windows of `context` ≥ n_layer·(window − 1) + 1 tokens shows the model its
full receptive field, so rollouts longer than the training window stay within what it was trained on.
"""

from __future__ import annotations

from typing import Any, Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import nn
from torch.nn import functional as F

from abstractor import registry as reg
from abstractor.contracts.model import DynamicsModel, Streamer, StreamStep


class CausalTransformerParams(BaseModel):
    """Params of `causal_transformer` (paper HMMWV: 8 layers, 8 heads, 256 wide, context 128)."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    n_layer: int = Field(default=4, ge=1, description="Number of transformer blocks.")
    n_head: int = Field(default=4, ge=1, description="Attention heads per block.")
    n_embd: int = Field(default=128, ge=1, description="Embedding width; a multiple of n_head.")
    context: int = Field(
        default=32, ge=1, description="Training window length T; the longest sequence for learned positions."
    )
    bias: bool = Field(default=False, description="Biases in the token embedding, LayerNorms and blocks.")
    head_hidden: int | None = Field(
        default=None, ge=1, description="Hidden width of the output head; None means n_embd."
    )
    dropout: float = Field(default=0.0, ge=0, lt=1, description="Dropout on attention and residuals.")
    position: Literal["learned", "rope"] = Field(
        default="rope",
        description="learned: absolute position embedding (T <= context); rope: rotary, relative positions.",
    )
    window: int | None = Field(
        default=None,
        ge=1,
        description="None: full causal attention; W: position t attends to t-W+1..t only (banded).",
    )
    rope_base: float = Field(default=10000.0, gt=0, description="Base of the rotary frequencies.")

    @model_validator(mode="after")
    def _consistent(self) -> CausalTransformerParams:
        if self.n_embd % self.n_head:
            raise ValueError(f"n_embd ({self.n_embd}) must be divisible by n_head ({self.n_head})")
        if self.position == "rope" and (self.n_embd // self.n_head) % 2:
            raise ValueError(
                f"rope needs an even head dimension, got n_embd/n_head = {self.n_embd // self.n_head}"
            )
        if self.window is not None and self.window > self.context:
            raise ValueError(f"window ({self.window}) must not exceed context ({self.context})")
        return self


def rope_tables(
    length: int, head_dim: int, base: float, device: torch.device, start: int | torch.Tensor = 0
) -> tuple[torch.Tensor, ...]:
    """Cosines and sines of the rotary angles pos · base^(-2i/head_dim) for pos = start..start+length-1.

    The angles are computed in float64, so large step counters keep full float32 accuracy.

    Returns:
        Shape: 2 × (length, head_dim/2), float32.
    """
    inv_freq = base ** (-torch.arange(0, head_dim, 2, device=device, dtype=torch.float64) / head_dim)
    pos = torch.arange(length, device=device, dtype=torch.float64) + start
    angles = torch.outer(pos, inv_freq)
    return angles.cos().float(), angles.sin().float()


def apply_rope(x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
    """Rotate channel pairs (i, i + head_dim/2) by the position's angles. Shape: (batch, head, time, head_dim)."""
    first, second = x.chunk(2, dim=-1)
    cos, sin = cos.to(x.dtype), sin.to(x.dtype)
    return torch.cat((first * cos - second * sin, first * sin + second * cos), dim=-1)


def banded_mask(length: int, window: int, device: torch.device) -> torch.Tensor:
    """True where query t may attend to key s, i.e. t-window < s <= t. Shape: (length, length)."""
    lag = torch.arange(length, device=device)[:, None] - torch.arange(length, device=device)[None, :]
    return (lag >= 0) & (lag < window)


def parameter_groups(module: nn.Module, weight_decay: float) -> list[dict[str, object]]:
    """AdamW groups: weight decay on every parameter with ≥2 dimensions, none on the others."""
    params = [p for p in module.parameters() if p.requires_grad]
    return [
        {"params": [p for p in params if p.dim() >= 2], "weight_decay": weight_decay},
        {"params": [p for p in params if p.dim() < 2], "weight_decay": 0.0},
    ]


class SelfAttention(nn.Module):
    """Multi-head causal self-attention, optionally banded and rotary."""

    def __init__(self, p: CausalTransformerParams) -> None:
        super().__init__()
        self.n_head, self.dropout = p.n_head, p.dropout
        self.qkv = nn.Linear(p.n_embd, 3 * p.n_embd, bias=p.bias)
        self.proj = nn.Linear(p.n_embd, p.n_embd, bias=p.bias)
        self.resid_dropout = nn.Dropout(p.dropout)

    def forward(
        self,
        x: torch.Tensor,
        rope: tuple[torch.Tensor, ...] | None,
        mask: torch.Tensor | None,
        kv: list[tuple[torch.Tensor, torch.Tensor]] | None = None,
    ) -> torch.Tensor:
        """Attend over the past.

        Args:
            x: Shape: (batch, time, n_embd).
            rope: Rotary (cos, sin) tables or None. Shape: 2 × (time, head_dim/2).
            mask: Banded boolean mask, or None for full causal attention. Shape: (time, time).
            kv: When given, the rotated keys and the values are appended to it. Shape: 2 × (B, H, T, D).

        Returns:
            Shape: (batch, time, n_embd).
        """
        batch, time, width = x.shape
        q, k, v = self.qkv(x).split(width, dim=2)  # 3 × (batch, time, n_embd)
        q, k, v = (t.view(batch, time, self.n_head, -1).transpose(1, 2) for t in (q, k, v))  # (B, H, T, D)
        if rope is not None:
            q, k = apply_rope(q, *rope), apply_rope(k, *rope)
        if kv is not None:
            kv.append((k, v))
        y = F.scaled_dot_product_attention(
            q,
            k,
            v,
            attn_mask=mask,
            dropout_p=self.dropout if self.training else 0.0,
            is_causal=mask is None,
        )  # (B, H, T, D)
        y = y.transpose(1, 2).reshape(batch, time, width)  # (B, T, n_embd)
        return self.resid_dropout(self.proj(y))


class MLP(nn.Module):
    """Position-wise 4x GELU feed-forward. Shape: (batch, time, n_embd) → same."""

    def __init__(self, p: CausalTransformerParams) -> None:
        super().__init__()
        self.up = nn.Linear(p.n_embd, 4 * p.n_embd, bias=p.bias)
        self.down = nn.Linear(4 * p.n_embd, p.n_embd, bias=p.bias)
        self.dropout = nn.Dropout(p.dropout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.dropout(self.down(F.gelu(self.up(x))))


class Block(nn.Module):
    """Pre-LayerNorm block: x + attn(ln(x)), then x + mlp(ln(x)). Shape: (batch, time, n_embd) → same."""

    def __init__(self, p: CausalTransformerParams) -> None:
        super().__init__()
        self.ln_attn = nn.LayerNorm(p.n_embd, bias=p.bias)
        self.attn = SelfAttention(p)
        self.ln_mlp = nn.LayerNorm(p.n_embd, bias=p.bias)
        self.mlp = MLP(p)

    def forward(
        self,
        x: torch.Tensor,
        rope: tuple[torch.Tensor, ...] | None,
        mask: torch.Tensor | None,
        kv: list[tuple[torch.Tensor, torch.Tensor]] | None = None,
    ) -> torch.Tensor:
        x = x + self.attn(self.ln_attn(x), rope, mask, kv)
        return x + self.mlp(self.ln_mlp(x))


@reg.models.register("causal_transformer", params=CausalTransformerParams)
class CausalTransformer(DynamicsModel):
    """GPT-style causal transformer predicting the normalized residual Δz at every position.

    Linear token embedding (+ learned absolute positions, or rotary positions in the attention),
    pre-LayerNorm blocks with full or banded causal attention, a final LayerNorm and a
    Linear → GELU → Linear head; weights initialized N(0, 0.02), biases zero.
    """

    params: CausalTransformerParams

    def __init__(self, params: CausalTransformerParams, n_state: int, n_action: int, n_context: int) -> None:
        super().__init__(params, n_state, n_action, n_context)
        p = params
        self.embed = nn.Linear(self.token_dim, p.n_embd, bias=p.bias)
        self.pos = nn.Embedding(p.context, p.n_embd) if p.position == "learned" else None
        self.dropout = nn.Dropout(p.dropout)
        self.blocks = nn.ModuleList(Block(p) for _ in range(p.n_layer))
        self.ln_final = nn.LayerNorm(p.n_embd, bias=p.bias)
        hidden = p.head_hidden or p.n_embd
        self.head = nn.Sequential(nn.Linear(p.n_embd, hidden), nn.GELU(), nn.Linear(hidden, n_state))
        self.apply(self._init_weights)

    @staticmethod
    def _init_weights(module: nn.Module) -> None:
        if isinstance(module, nn.Linear | nn.Embedding):
            nn.init.normal_(module.weight, mean=0.0, std=0.02)
        if isinstance(module, nn.Linear) and module.bias is not None:
            nn.init.zeros_(module.bias)

    @property
    def context_length(self) -> int:
        return self.params.context

    @property
    def receptive_field(self) -> int | None:
        p = self.params
        if p.position == "learned":
            return p.context
        if p.window is None:
            return None
        return p.n_layer * (p.window - 1) + 1

    @classmethod
    def history_params(cls, history: int) -> dict[str, Any]:
        """The training window `context` (a `window` stays as it is)."""
        return {"context": history}

    def with_context(self, context: int) -> CausalTransformer:
        """Same blocks; rotary models get a `context`-token window, learned ones a `context` window."""
        p = self.params
        update: dict[str, int | None] = (
            {"window": context, "context": max(p.context, context)}
            if p.position == "rope"
            else {"context": context, "window": None}
        )
        params = CausalTransformerParams.model_validate({**p.model_dump(), **update})
        return CausalTransformer(params, self.n_state, self.n_action, self.n_context)

    def streamer(self, batch: int) -> TransformerStreamer | None:
        """A KV-cache streamer when positions are rotary and attention is banded, else None."""
        p = self.params
        if p.position != "rope" or p.window is None:
            return None
        return TransformerStreamer(self, batch)

    def stream_step(self) -> TransformerStreamStep | None:
        """The KV-cache step as a pure function (for ONNX export) when the model streams, else None."""
        p = self.params
        if p.position != "rope" or p.window is None:
            return None
        return TransformerStreamStep(self)

    def num_parameters(self) -> int:
        """The number of trainable scalars."""
        return sum(p.numel() for p in self.parameters() if p.requires_grad)

    def parameter_groups(self, weight_decay: float) -> list[dict[str, object]]:
        """AdamW param groups: `weight_decay` on ≥2-D tensors, 0 on the rest (biases, LayerNorms)."""
        return parameter_groups(self, weight_decay)

    def forward(
        self,
        tokens: torch.Tensor,
        start: int | torch.Tensor = 0,
        kv: list[tuple[torch.Tensor, torch.Tensor]] | None = None,
    ) -> torch.Tensor:
        """Predict Δz at every position.

        Args:
            tokens: Shape: (batch, time, token_dim); time ≤ context unless position is rope.
            start: Rotary position of the first token (only relative positions matter to the output).
            kv: When given, each block's rotated keys and values are appended to it (for streaming).

        Returns:
            Normalized residuals; position t depends on tokens 0..t only. Shape: (batch, time, n_state).

        Raises:
            ValueError: the token width is wrong, or time > context with learned positions.
        """
        p = self.params
        if tokens.dim() != 3 or tokens.shape[-1] != self.token_dim:
            raise ValueError(
                f"expected tokens of shape (batch, time, {self.token_dim}), got {tuple(tokens.shape)}"
            )
        time = tokens.shape[1]
        x = self.embed(tokens)  # (batch, time, n_embd)
        rope = None
        if self.pos is not None:
            if time > p.context:
                raise ValueError(
                    f"sequence of {time} tokens exceeds context {p.context}; learned positions cannot "
                    f"extrapolate (use position: rope, or feed at most {p.context} tokens)"
                )
            x = x + self.pos(torch.arange(time, device=tokens.device))  # (time, n_embd) broadcast
        else:
            rope = rope_tables(time, p.n_embd // p.n_head, p.rope_base, tokens.device, start)
        mask = (
            banded_mask(time, p.window, tokens.device) if p.window is not None and time > p.window else None
        )
        x = self.dropout(x)
        for block in self.blocks:
            x = block(x, rope, mask, kv)  # (batch, time, n_embd)
        return self.head(self.ln_final(x))  # (batch, time, n_state)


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
