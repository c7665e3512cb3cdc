"""The provider contract (defined in `abstractor.contracts.env`, re-exported here): the reduced state of
`num_envs` systems, advanced one model step at a time.

Two implementations: `NRDProvider` (the frozen model, all envs in one batch) and `BackendProvider`
(the high-fidelity simulators, the state projected through P). Tasks see only this interface, so
transfer is "swap the provider".
"""

from __future__ import annotations

from abstractor.contracts.env import Layout, Provider, WarmStart

__all__ = ["Layout", "Provider", "WarmStart"]
