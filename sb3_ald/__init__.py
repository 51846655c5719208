"""sb3-ald: Actor-Learner Distillation for Stable-Baselines3.

Importing the package registers the paper's environments with gymnasium
(IMaze-9-v0, IMaze-15-v0, MetaFetch-3-v0, MetaFetch-4-v0).
"""

import envs  # noqa: F401  (registers the environments)
from sb3_ald.ald import ALD
from sb3_ald.gtrxl import GTrXL, GTrXLMemory
from sb3_ald.policies import (
    AsymmetricPolicy,
    CnnAsymmetricPolicy,
    CnnGTrXLPolicy,
    CnnLstmPolicy,
    GTrXLPolicy,
    LstmPolicy,
)
from sb3_ald.version import __version__
from sb3_ald.vmpo import VMPO

__all__ = [
    "ALD",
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
