"""ALD: Actor-Learner Distillation (Parisotto & Salakhutdinov, 2021), figure 2 of the paper.

A small actor (``policy``, an LSTM by default) acts; a large learner (``learner_policy``, a GTrXL) is
trained with V-MPO on the actor's trajectories and never acts; the actor is distilled from the
learner continually. Per rollout, the learner runner (the target learner, in inference) goes over
the trajectories carrying its memory per env and stores its logits and values with them; the
learner trains on batches of those (V-trace with rho = pi_L / pi_A, plus KL(pi_A || pi_L) into the
learner); the same trajectories go to a replay from which ``n_distill_workers`` threads distill the
actor, lock-free. Every ``actor_update_interval`` distill steps the acting copy gets the actor's
parameters. ``predict`` runs the actor: it is the model to deploy.
"""

from __future__ import annotations

import inspect
import sys
from collections.abc import Callable
from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv

from sb3_ald.buffers import ReplayBuffer, TrajectoryBatch
from sb3_ald.checks import check_int, check_positive
from sb3_ald.distill import HogwildAdam
from sb3_ald.distillation import Distillation, check_distill_in, distill_mode
from sb3_ald.learning.objective import LossTerm
from sb3_ald.policies import (
    POLICY_ALIASES,
    AsymmetricPolicy,
    GTrXLPolicy,
    LstmPolicy,
    RecurrentSequencePolicy,
)
from sb3_ald.vmpo import VMPO, VMPOArguments

if sys.version_info >= (3, 11):
    from typing import Unpack
else:  # typing_extensions comes with torch
    from typing_extensions import Unpack

_NOT_PASSED = ("self", "policy", "env", "_init_setup_model")  # VMPO's parameters ALD has its own of
_VMPO_DEFAULTS = {name: p.default for name, p in inspect.signature(VMPO.__init__).parameters.items()}


class ALD(VMPO):
    """Actor-Learner Distillation over SB3's on-policy loop. Beside its own arguments it takes every one
    of :class:`~sb3_ald.vmpo.VMPO`'s (``learning_rate``, ``n_steps``, ...: the keys of
    :class:`~sb3_ald.vmpo.VMPOArguments`) as keywords, documented there, with the same defaults.

    :param policy: the actor ("LstmPolicy" by default in the paper; any recurrent policy alias or class).
    :param learner_policy: the learner ("GTrXLPolicy").
    :param learner_policy_kwargs: the learner's constructor arguments (``d_model``, ``n_layers``, ...);
        its features extractor is the actor's unless given here.
    :param n_distill_workers: N_D, distill threads; with 0 the learner's thread distills inline after
        each update, up to the DpRL. Synchronous learning (``async_learner=False``) distills in one thread
        beside each update (any N_D > 0), deterministically (:mod:`sb3_ald.distillation`).
    :param distill_in: where the distill workers run. ``"threads"``: threads of this process.
        ``"process"``: one process of its own (any N_D > 0) that distills beside each update, the actor's
        parameters and the replay in shared memory, as deterministically as synchronous threads: on two
        cores it keeps the distill steps' small ops from taking turns with the update's on the interpreter
        lock. It starts with each ``learn()``, so the script needs the ``if __name__ == "__main__":`` guard.
    :param replay_size: trajectories the distillation replay keeps (FIFO).
    :param distill_batch_size: trajectories per distill step (default: ``batch_size``).
    :param distill_policy_coef: alpha_pi, weight of KL(pi_A || pi_L).
    :param distill_value_coef: alpha_V, weight of the value distillation loss (paper: 0, 0.1 or 1).
    :param actor_update_interval: K_A, distill steps between refreshes of the acting copy.
    :param learner_kl_coef: weight of KL(pi_A || pi_L) in the learner's loss (gradient into the learner).
    :param distill_learning_rate: Adam's learning rate for distilling the actor; None: ``learning_rate``
        (one rate for both, as in the paper). A transformer learner may want a lower rate than the small
        actor's distillation keeps up with.
    :param target_dprl: actor agent steps distilled per learner agent step to hold; the distill workers
        wait when ahead and the learner when behind. The default is where the paper finds gains
        saturate; unthrottled workers mostly take CPU from the learner. None lets both run as fast as
        they go (synchronous mode then uses 4).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = POLICY_ALIASES
    learner: RecurrentSequencePolicy  # built in _setup_model
    # ALD's presets (sb3_ald/presets/ald[_cpu].yml) are for its LSTM actor
    preset_families: ClassVar[tuple[tuple[type, str | None], ...]] = (
        (AsymmetricPolicy, None),
        (GTrXLPolicy, None),
        (LstmPolicy, "ald"),
    )
    distill_learning_rate: float | None = None  # what models saved before the setting existed load with
    distill_in: str = "threads"  # likewise

    def __init__(
        self,
        policy: str | type[RecurrentSequencePolicy] = "LstmPolicy",
        env: GymEnv | str | None = None,
        learner_policy: str | type[RecurrentSequencePolicy] = "GTrXLPolicy",
        learner_policy_kwargs: dict[str, Any] | None = None,
        n_distill_workers: int = 8,
        distill_in: str = "threads",
        replay_size: int | None = None,
        distill_batch_size: int | None = None,
        distill_policy_coef: float = 1.0,
        distill_value_coef: float = 0.1,
        actor_update_interval: int = 10,
        learner_kl_coef: float = 1.0,
        target_dprl: float | None = 10.0,
        distill_learning_rate: float | None = None,
        _init_setup_model: bool = True,
        **vmpo_arguments: Unpack[VMPOArguments],
    ) -> None:
        self.learner_policy_class = _learner_class(learner_policy, self.policy_aliases)
        batch_size = vmpo_arguments.get("batch_size", _VMPO_DEFAULTS["batch_size"])
        check_int("batch_size", batch_size, 1)  # before the defaults derived from it
        replay_size = 50 * batch_size if replay_size is None else replay_size
        distill_batch_size = batch_size if distill_batch_size is None else distill_batch_size
        check_int("n_distill_workers", n_distill_workers, 0)
        check_distill_in(distill_in)
        check_int("replay_size", replay_size, batch_size, bound=f"batch_size ({batch_size})")
        check_int("distill_batch_size", distill_batch_size, 1)
        check_int("actor_update_interval", actor_update_interval, 1)
        for name, value in (
            ("distill_policy_coef", distill_policy_coef),
            ("distill_value_coef", distill_value_coef),
            ("learner_kl_coef", learner_kl_coef),
        ):
            check_positive(name, value, allow_zero=True)
        check_positive("distill_learning_rate", distill_learning_rate, allow_none=True)
        check_positive("target_dprl", target_dprl, allow_none=True)
        self.learner_policy_kwargs = dict(learner_policy_kwargs or {})
        self.n_distill_workers = n_distill_workers
        self.distill_in = distill_in
        self.replay_size = replay_size
        self.distill_batch_size = distill_batch_size
        self.distill_policy_coef = distill_policy_coef
        self.distill_value_coef = distill_value_coef
        self.actor_update_interval = actor_update_interval
        self.learner_kl_coef = learner_kl_coef
        self.target_dprl = target_dprl
        self.distill_learning_rate = distill_learning_rate
        super().__init__(policy, env, _init_setup_model=_init_setup_model, **vmpo_arguments)

    # ------------------------------------------------------------------ setup, save, load
    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        learner_kwargs = {"features_extractor_class": self._actor_extractor(), **self.learner_policy_kwargs}
        self.learner = self.learner_policy_class(
            self.observation_space, self.action_space, self.lr_schedule, **learner_kwargs
        ).to(self.device)
        super()._setup_model()  # the actor (self.policy), its copies, the runner and the objective
        self.policy.optimizer = HogwildAdam(self.policy.parameters(), lr=self._distill_lr())
        self.distillation = Distillation(
            self.policy,
            self.learner,
            self.channel,
            self._params_lock,
            replay_size=self.replay_size,
            batch_size=self.distill_batch_size,
            policy_coef=self.distill_policy_coef,
            value_coef=self.distill_value_coef,
            n_workers=self.n_distill_workers,
            actor_update_interval=self.actor_update_interval,
            target_dprl=self.target_dprl,
            mode=distill_mode(self.learns_in_thread, self.n_distill_workers, self.distill_in),
            paced=self.learner_loop.paced,
            learning_rate=self._distill_lr,
            seed=self.seed,
        )
        self.parts.append(self.distillation)
        self.runner.sinks.append(self.distillation.receive)  # the target's outputs: distillation's targets
        self.objective.terms.append(actor_kl_term(self.learner, self.learner_kl_coef))
        self.distillation.publish_actor()

    @property
    def replay_buffer(self) -> ReplayBuffer:
        """The distillation replay. SB3's ``CheckpointCallback(save_replay_buffer=True)`` looks for it and
        then checkpoints with :meth:`save_replay_buffer`, which keeps all an exact resume needs."""
        return self.distillation.replay

    def _distill_lr(self) -> float:
        """The actor's distillation rate: its own, else the learner's schedule at the current progress."""
        if self.distill_learning_rate is not None:
            return self.distill_learning_rate
        return self.lr_schedule(self._current_progress_remaining)

    def _actor_extractor(self) -> type | None:
        """The actor's features extractor class, which the learner takes unless told otherwise (a
        ``CnnLstmPolicy`` actor gets a CNN learner); None: the policy's default for the space."""
        explicit = self.policy_kwargs.get("features_extractor_class")
        if explicit is not None:
            return explicit
        default = inspect.signature(self.policy_class.__init__).parameters.get("features_extractor_class")
        return None if default is None or default.default is inspect.Parameter.empty else default.default


def _full_signature(init: Callable[..., None]) -> inspect.Signature:
    """ALD's own parameters, then VMPO's (keyword-only), as ``inspect`` and Sphinx show the constructor;
    IDEs read VMPO's from ``Unpack[VMPOArguments]``."""
    own = inspect.signature(init).parameters
    mine = [p for name, p in own.items() if p.kind is not p.VAR_KEYWORD and name != "_init_setup_model"]
    vmpo = inspect.signature(VMPO.__init__).parameters
    theirs = [p.replace(kind=p.KEYWORD_ONLY) for name, p in vmpo.items() if name not in _NOT_PASSED]
    setup = own["_init_setup_model"].replace(kind=inspect.Parameter.KEYWORD_ONLY)
    return inspect.Signature([*mine, *theirs, setup], return_annotation=None)


ALD.__init__.__signature__ = _full_signature(ALD.__init__)  # type: ignore[attr-defined]


def actor_kl_term(learner: RecurrentSequencePolicy, coef: float) -> LossTerm:
    """The learner's loss term KL(pi_A || pi_L), with gradient into the learner only; at weight 0 (the CPU
    preset) only logged, so the backward pass does not go through it."""

    def term(batch: TrajectoryBatch, logits: th.Tensor) -> tuple[th.Tensor, dict[str, float]]:
        logits = logits if coef > 0 else logits.detach()
        kl = learner.action_dist.kl(batch.behaviour_logits.detach(), logits).mean()
        return coef * kl, {"train/learner_actor_kl": kl.item()}

    return term


def _learner_class(
    learner_policy: str | type, aliases: dict[str, type[BasePolicy]]
) -> type[RecurrentSequencePolicy]:
    learners = sorted(name for name, cls in aliases.items() if getattr(cls, "is_learner", False))
    cls = aliases.get(learner_policy) if isinstance(learner_policy, str) else learner_policy
    if not (isinstance(cls, type) and issubclass(cls, RecurrentSequencePolicy) and cls.is_learner):
        raise ValueError(
            f"learner_policy must be a learner: one of {learners} or a RecurrentSequencePolicy subclass with "
            f"is_learner = True, got {learner_policy!r}"
        )
    return cls
