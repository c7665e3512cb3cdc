"""Data collection and datasets: plan episodes, simulate them in parallel, store them in zarr.

`collect` runs the collection stage of a spec; `open_dataset` reads what it wrote. The on-disk
layout is described in `abstractor.data.dataset`.
"""

from abstractor.data.collect import CollectionProgress, CollectionReport, collect
from abstractor.data.dataset import FORMAT, FORMAT_VERSION, EpisodeRecord
from abstractor.data.episodes import CollectionError, EpisodeResult, EpisodeRunner, episode_plan, episode_seed
from abstractor.data.executor import CollectionJob, Executor, ProcessExecutor, SerialExecutor, local_executor
from abstractor.data.metadata import collection_key, dataset_path, root_attrs
from abstractor.data.reader import Dataset, open_dataset

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "CollectionError",
    "CollectionJob",
    "CollectionProgress",
    "CollectionReport",
    "Dataset",
    "EpisodeRecord",
    "EpisodeResult",
    "EpisodeRunner",
    "Executor",
    "ProcessExecutor",
    "SerialExecutor",
    "collect",
    "collection_key",
    "dataset_path",
    "episode_plan",
    "episode_seed",
    "local_executor",
    "open_dataset",
    "root_attrs",
]
