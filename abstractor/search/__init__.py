"""Automated abstraction search: an Optuna study over the candidate abstractions of a spec.

`space` turns a spec's `search:` section into candidates and compiles each into a full spec;
`hierarchy` measures a candidate level by level (one-step, open-loop, closed-loop) and its cost;
`study` holds the storage, samplers, budget and retries; `worker` is the trial objective and the
deletion tests; `results`, `outputs` and `plots` rank, write and draw; `run` ties them together.
"""

from abstractor.search.run import SearchFailed, SearchResult, run_search, search_dir, search_key
from abstractor.search.space import SearchSpace, SpecSource
from abstractor.search.worker import SearchEvents

__all__ = [
    "SearchEvents",
    "SearchFailed",
    "SearchResult",
    "SearchSpace",
    "SpecSource",
    "run_search",
    "search_dir",
    "search_key",
]
