"""sb3-ald: Actor-Learner Distillation for Stable-Baselines3.

Importing the package registers the paper's environments with gymnasium
(IMaze-9-v0, IMaze-15-v0, MetaFetch-3-v0, MetaFetch-4-v0). The algorithms and policies load on
first use, so ``sb3_ald.runtime`` (the deployable actor) imports without torch.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from sb3_ald import paper_envs  # noqa: F401  (registers the environments)
from sb3_ald.version import __version__

if TYPE_CHECKING:
    from sb3_ald.ald import ALD
    from sb3_ald.appo import APPO
    from sb3_ald.gtrxl import GTrXL, GTrXLMemory
    from sb3_ald.policies import (
        AsymmetricPolicy,
        CnnAsymmetricPolicy,
        CnnGTrXLPolicy,
        CnnLstmPolicy,
        GTrXLPolicy,
        LstmPolicy,
    )
    from sb3_ald.vmpo import VMPO

_POLICIES = (
    "AsymmetricPolicy",
    "CnnAsymmetricPolicy",
    "CnnGTrXLPolicy",
    "CnnLstmPolicy",
    "GTrXLPolicy",
    "LstmPolicy",
)
_HOMES = {
    "ALD": "sb3_ald.ald",
    "APPO": "sb3_ald.appo",
    "VMPO": "sb3_ald.vmpo",
    "GTrXL": "sb3_ald.gtrxl",
    "GTrXLMemory": "sb3_ald.gtrxl",
    **{name: "sb3_ald.policies" for name in _POLICIES},
}

__all__ = [
    "ALD",
    "APPO",
    "VMPO",
    "AsymmetricPolicy",
    "CnnAsymmetricPolicy",
    "CnnGTrXLPolicy",
    "CnnLstmPolicy",
    "GTrXL",
    "GTrXLMemory",
    "GTrXLPolicy",
    "LstmPolicy",
    "__version__",
]


def __getattr__(name: str) -> Any:
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'sb3_ald' has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *__all__})
