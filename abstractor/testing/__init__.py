"""Contract test suites, one per plugin kind, for plugin authors' tests to subclass.

Example::

    from abstractor.testing import BackendContract

    class TestMyBackend(BackendContract):
        plugin_name = "my.backend"
        params = {"model": "tiny"}
"""

from abstractor.testing.contracts import (
    BackendContract,
    DerivedContract,
    ExcitationContract,
    ModelContract,
    PluginContract,
    contract_for,
)
from abstractor.testing.control import LearnerContract, ShieldContract, SpecEnvironment, TaskContract

__all__ = [
    "BackendContract",
    "DerivedContract",
    "ExcitationContract",
    "LearnerContract",
    "ModelContract",
    "PluginContract",
    "ShieldContract",
    "SpecEnvironment",
    "TaskContract",
    "contract_for",
]
