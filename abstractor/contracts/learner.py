"""Learner contract: train a policy on a vectorised environment and export it."""

from __future__ import annotations

import abc
import contextlib
import logging
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pydantic import BaseModel


@contextlib.contextmanager
def quiet_torch_export() -> Iterator[None]:
    """Keep torch's TorchScript deprecation notices and the ONNX exporter's chatter out of the console.

    torch 2.13 deprecates torch.jit (still the simplest self-contained policy file) and its dynamo ONNX
    exporter logs notices ("torchvision is not installed") and warns about its own internals; none of
    them concern a user.
    """
    exporter = logging.getLogger("torch.onnx")
    level = exporter.level
    exporter.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message=r"`torch\.jit\.", category=DeprecationWarning)
            warnings.filterwarnings("ignore", message=r".*LeafSpec", category=FutureWarning)
            warnings.filterwarnings("ignore", module=r"torch\.(onnx|export|_export|fx)")
            yield
    finally:
        exporter.setLevel(level)


class Learner(abc.ABC):
    """A policy-optimisation algorithm.

    Args:
        params: The validated params of this learner plugin.
    """

    def __init__(self, params: BaseModel) -> None:
        self.params = params

    @abc.abstractmethod
    def learn(self, env: Any, log_dir: Path, init: Path | None = None) -> Path:
        """Train on `env` (a TaskEnv), logging under `log_dir`; returns the final checkpoint path.

        Args:
            init: A checkpoint this learner wrote, to start from instead of fresh weights (a warm
                start: `abstractor refine` re-learns each round's policy from the previous one). A
                `log_dir` that already holds checkpoints resumes from them and ignores `init`. A
                learner that cannot warm start raises UsageError when given one.
        """

    @abc.abstractmethod
    def export(self, checkpoint: Path, out_dir: Path) -> list[Path]:
        """Write deployable policies (ONNX, TorchScript) from `checkpoint`; returns their paths."""

    def exploration_std(self, checkpoint: Path) -> Any:
        """The standard deviation of the policy's exploration noise on its raw outputs at `checkpoint`
        (a tensor of shape (n_actions,)), or None when the learner has none; `abstractor refine` drives
        the simulator with it."""
        return None
