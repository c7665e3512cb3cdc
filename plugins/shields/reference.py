"""The `fk_box_clearance` filter's rule computed the plain way, for tests and benchmarks to hold the fast
one against: every fraction of the path to every fallback candidate checked, then the best clear one."""

from __future__ import annotations

import torch

from plugins.shields.fk_clearance import FkBoxClearance
from plugins.shields.fk_clearance_params import FkBoxClearanceParams


class CheckEverything(FkBoxClearance):
    """`FkBoxClearance` whose filter checks all `checks` fractions of every candidate (no early exit)."""

    def _blocked(self, current: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        params = self.params
        assert isinstance(params, FkBoxClearanceParams)
        checks = params.checks
        hits = [self.clearance(current + (k / checks) * step) < params.margin for k in range(1, checks + 1)]
        return torch.stack(hits).any(dim=0)

    def _farthest_clear(
        self, current: torch.Tensor, partial: torch.Tensor, forward: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        m, n, joints = partial.shape
        start = current[None].expand_as(partial).reshape(-1, joints)
        clear = ~self._blocked(start, partial.reshape(-1, joints)).reshape(m, n)
        score = torch.where(clear, forward, -1.0)
        best = score.argmax(dim=0)
        return partial[best, torch.arange(n, device=current.device)], score.gather(0, best[None])[0] > 0
