"""A GPT-style causal transformer over tokens [z, a, c], the NRD model.

Read top to bottom: rotary position tables, the causal self-attention (full or banded), the 4x GELU
MLP, the pre-LayerNorm block, and the model that stacks them between a token embedding and a
Linear → GELU → Linear head. The output at position t is the normalized residual Δz_t, which depends
only on tokens 0..t. With `position: rope` the model sees only relative positions, so it also runs
on sequences longer than `context`; with `position: learned` the sequence is at most `context` long.

Streaming (`position: rope` with a `window`; `plugins.models.transformer_stream`): each sequence
keeps a per-layer cache of the keys and values of its last `window` tokens, and a step runs one token
through the blocks. Rotary positions are absolute step counters computed in float64, so a cached key keeps the rotation of the position it was
written at and attention sees only the relative lag, exactly as in a full banded forward pass over the
whole sequence. Training on windows of `context` ≥ n_layer·(window − 1) + 1 tokens shows the model its
full receptive field, so rollouts longer than the training window stay within what it was trained on.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Literal

import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import nn
from torch.nn import functional as F

from abstractor import registry as reg
from abstractor.contracts.model import DynamicsModel

if TYPE_CHECKING:
    from plugins.models.transformer_stream import TransformerStreamer, TransformerStreamStep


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
        from plugins.models.transformer_stream import TransformerStreamer

        p = self.params
        if p.position != "rope" or p.window is None:
            return None
        return TransformerStreamer(self, batch)

    def stream_step(self) -> TransformerStreamStep | None:
        """The KV-cache step as a pure function (for ONNX export) when the model streams, else None."""
        from plugins.models.transformer_stream import TransformerStreamStep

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
