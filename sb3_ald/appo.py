"""APPO: the baselines (LSTM, GTrXL) trained with PPO's objective instead of V-MPO, IMPALA-style.

``APPO("GTrXLPolicy", env)`` is a GTrXL trained with PPO's clipped surrogate to its target network, with
V-trace advantages, as RLlib's APPO trains (:class:`~sb3_ald.learning.ppo.PPOObjective`): the same model,
loop and acting as :class:`~sb3_ald.vmpo.VMPO`, which stays the V-MPO baselines' name. It is
``VMPO(..., learner_objective="ppo")`` with PPO's defaults for the passes over each batch.
"""

from __future__ import annotations

import inspect
import sys
from typing import Any, ClassVar

from stable_baselines3.common.type_aliases import GymEnv

from sb3_ald.policies import AsymmetricPolicy, GTrXLPolicy, LstmPolicy, RecurrentSequencePolicy
from sb3_ald.vmpo import VMPO, VMPOArguments

if sys.version_info >= (3, 11):
    from typing import Unpack
else:  # typing_extensions comes with torch
    from typing_extensions import Unpack

#: what APPO changes of VMPO's defaults
APPO_DEFAULTS: dict[str, Any] = {"learner_objective": "ppo", "n_epochs": 4, "n_minibatches": 4}


class APPO(VMPO):
    """VMPO's baselines with PPO as the objective: 4 passes over each batch in 4 minibatches of its
    trajectories by default (at most ``batch_size``). Every other argument is VMPO's; V-MPO's own (the duals,
    ``eps_*``, ``top_fraction``) do not apply."""

    preset_families: ClassVar[tuple[tuple[type, str | None], ...]] = (
        (AsymmetricPolicy, None),
        (GTrXLPolicy, "vmpo_gtrxl_ppo"),
        (LstmPolicy, "vmpo_ppo"),
    )

    def __init__(
        self,
        policy: str | type[RecurrentSequencePolicy],
        env: GymEnv | str | None,
        **vmpo_arguments: Unpack[VMPOArguments],
    ) -> None:
        objective = vmpo_arguments.pop("learner_objective", "ppo")
        if objective != "ppo":
            raise ValueError(
                f"APPO trains with learner_objective='ppo' (VMPO is the V-MPO baselines' class), got "
                f"{objective!r}"
            )
        n_minibatches = min(APPO_DEFAULTS["n_minibatches"], vmpo_arguments.get("batch_size", 64))
        vmpo_arguments.setdefault("n_epochs", APPO_DEFAULTS["n_epochs"])
        vmpo_arguments.setdefault("n_minibatches", n_minibatches)
        super().__init__(policy, env, learner_objective="ppo", **vmpo_arguments)

    @classmethod
    def from_preset(cls, preset: str, env_id: str, **overrides: Any) -> APPO:  # type: ignore[override]
        """VMPO's ``from_preset`` on the PPO entries (``vmpo_ppo_cpu.yml``, ``vmpo_gtrxl_ppo_cpu.yml``)."""
        overrides.pop("learner_objective", None)  # the families are PPO's already
        if preset != "cpu":
            raise ValueError(f"APPO has CPU presets only (the paper's are V-MPO's), got preset={preset!r}")
        return super().from_preset(preset, env_id, **overrides)  # type: ignore[return-value]


def _signature() -> inspect.Signature:
    """VMPO's constructor with APPO's defaults, as ``inspect`` and Sphinx show it."""
    vmpo = inspect.signature(VMPO.__init__)
    params = [p.replace(default=APPO_DEFAULTS.get(name, p.default)) for name, p in vmpo.parameters.items()]
    return vmpo.replace(parameters=params)


APPO.__init__.__signature__ = _signature()  # type: ignore[attr-defined]
