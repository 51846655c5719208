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

import time
from typing import Any, ClassVar

import torch as th
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule

from sb3_ald.buffers import ReplayBuffer, TrajectoryBatch
from sb3_ald.distill import Distiller, HogwildAdam
from sb3_ald.losses import categorical_kl
from sb3_ald.policies import POLICY_ALIASES, RecurrentSequencePolicy, SequenceOutput
from sb3_ald.vmpo import VMPO

# DpRL of the synchronous mode when `target_dprl` is None: the calibration's 4 distill steps per update.
_SYNC_DPRL = 4.0


class ALD(VMPO):
    """Actor-Learner Distillation over SB3's on-policy loop; arguments not listed here are VMPO's.

    :param policy: the actor ("LstmPolicy" by default in the paper; any recurrent policy alias or class).
    :param learner_policy: the learner ("GTrXLPolicy").
    :param learner_policy_kwargs: the learner's constructor arguments (``d_model``, ``n_layers``, ...).
    :param n_distill_workers: N_D, distill threads; with 0 the learner's thread distills inline after
        each update, up to the DpRL (as synchronous mode does).
    :param replay_size: trajectories the distillation replay keeps (FIFO).
    :param distill_batch_size: trajectories per distill step (default: ``batch_size``).
    :param distill_policy_coef: alpha_pi, weight of KL(pi_A || pi_L).
    :param distill_value_coef: alpha_V, weight of the value distillation loss (paper: 0, 0.1 or 1).
    :param actor_update_interval: K_A, distill steps between refreshes of the acting copy.
    :param learner_kl_coef: weight of KL(pi_A || pi_L) in the learner's loss (gradient into the learner).
    :param target_dprl: actor agent steps distilled per learner agent step to hold; the distill workers
        wait when ahead and the learner when behind. The default is where the paper finds gains
        saturate; unthrottled workers mostly take CPU from the learner. None lets both run as fast as
        they go (synchronous mode then uses 4).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = POLICY_ALIASES

    def __init__(
        self,
        policy: str | type[RecurrentSequencePolicy] = "LstmPolicy",
        env: GymEnv | str | None = None,
        learner_policy: str | type[RecurrentSequencePolicy] = "GTrXLPolicy",
        learner_policy_kwargs: dict[str, Any] | None = None,
        n_distill_workers: int = 8,
        replay_size: int | None = None,
        distill_batch_size: int | None = None,
        distill_policy_coef: float = 1.0,
        distill_value_coef: float = 0.1,
        actor_update_interval: int = 10,
        learner_kl_coef: float = 1.0,
        target_dprl: float | None = 10.0,
        learning_rate: float | Schedule = 1e-4,
        batch_size: int = 64,
        _init_setup_model: bool = True,
        **kwargs: Any,
    ) -> None:
        self.learner_policy_class = _learner_class(learner_policy, self.policy_aliases)
        replay_size = 50 * batch_size if replay_size is None else replay_size
        distill_batch_size = batch_size if distill_batch_size is None else distill_batch_size
        if not isinstance(n_distill_workers, int) or n_distill_workers < 0:
            raise ValueError(f"n_distill_workers must be an integer >= 0, got {n_distill_workers!r}")
        if not isinstance(replay_size, int) or replay_size < batch_size:
            raise ValueError(
                f"replay_size must be an integer >= batch_size ({batch_size}), got {replay_size!r}"
            )
        if not isinstance(distill_batch_size, int) or distill_batch_size < 1:
            raise ValueError(f"distill_batch_size must be an integer >= 1, got {distill_batch_size!r}")
        if not isinstance(actor_update_interval, int) or actor_update_interval < 1:
            raise ValueError(f"actor_update_interval must be an integer >= 1, got {actor_update_interval!r}")
        for name, value in (
            ("distill_policy_coef", distill_policy_coef),
            ("distill_value_coef", distill_value_coef),
            ("learner_kl_coef", learner_kl_coef),
        ):
            if value < 0:
                raise ValueError(f"{name} must be >= 0, got {value!r}")
        if target_dprl is not None and target_dprl <= 0:
            raise ValueError(f"target_dprl must be > 0 or None, got {target_dprl!r}")
        self.learner_policy_kwargs = dict(learner_policy_kwargs or {})
        self.n_distill_workers = n_distill_workers
        self.replay_size = replay_size
        self.distill_batch_size = distill_batch_size
        self.distill_policy_coef = distill_policy_coef
        self.distill_value_coef = distill_value_coef
        self.actor_update_interval = actor_update_interval
        self.learner_kl_coef = learner_kl_coef
        self.target_dprl = target_dprl
        super().__init__(
            policy, env, learning_rate=learning_rate, batch_size=batch_size, _init_setup_model=False, **kwargs
        )
        if _init_setup_model:
            self._setup_model()

    # ------------------------------------------------------------------ setup, save, load
    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.learner = self.learner_policy_class(
            self.observation_space, self.action_space, self.lr_schedule, **self.learner_policy_kwargs
        ).to(self.device)
        super()._setup_model()  # the actor (self.policy), the duals, the acting and target copies
        self.policy.optimizer = HogwildAdam(self.policy.parameters(), lr=self.lr_schedule(1))
        self.replay = ReplayBuffer(self.replay_size, seed=self.seed)
        self._distiller = Distiller(
            self.policy,
            self.policy.optimizer,
            self.replay,
            self.distill_batch_size,
            self.distill_policy_coef,
            self.distill_value_coef,
            self.n_distill_workers,
            may_step=self._distill_may_step,
            after_step=self._after_distill_step,
            learning_rate=lambda: self.lr_schedule(self._current_progress_remaining),
        )
        self._offer_actor()

    def _excluded_save_params(self) -> list[str]:
        return [*super()._excluded_save_params(), "learner", "replay", "_distiller"]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        names, others = super()._get_torch_save_params()
        return [*names, "learner", "learner.optimizer"], others

    def _publish_loaded(self) -> None:
        """The learner's target from the learner, the acting copy from the actor."""
        self._publish_target()
        self._offer_actor()

    def learn(self, total_timesteps: int, *args: Any, tb_log_name: str = "ALD", **kwargs: Any) -> ALD:
        """VMPO's loop with the distill workers alongside; TensorBoard runs are named ``ALD_<n>``."""
        return super().learn(total_timesteps, *args, tb_log_name=tb_log_name, **kwargs)  # type: ignore[return-value]

    # ------------------------------------------------------------------ the loop's hooks
    @property
    def learner_model(self) -> RecurrentSequencePolicy:
        return self.learner

    def _start_workers(self) -> None:
        super()._start_workers()
        if self.async_learner:
            self._distiller.start()

    def _stop_workers(self) -> None:
        self._distiller.stop()
        super()._stop_workers()

    def _check_workers(self) -> None:
        super()._check_workers()
        self._distiller.check()

    def _submit(self, rollout: TrajectoryBatch) -> None:
        self._distiller.check()
        super()._submit(rollout)

    def _initial_runner_state(self, n_envs: int) -> Any:
        return self.target_policy.initial_state(n_envs)  # the learner's whole state: actors never hold it

    def _runner_start_state(self, rollout: TrajectoryBatch) -> Any:
        return rollout.learner_state

    def _runner_carried_state(self, final_state: Any) -> Any:
        return final_state

    def _runner_outputs(self, rollout: TrajectoryBatch, out: SequenceOutput) -> None:
        """The target learner's logits and normalised values: V-MPO's target and distillation's."""
        rollout.target_logits = out.logits
        rollout.target_values = out.values
        self.replay.add(rollout)

    def _learner_start_state(self, batch: TrajectoryBatch) -> Any:
        return batch.learner_state

    def _regulariser(self, batch: TrajectoryBatch, logits: th.Tensor) -> tuple[th.Tensor, dict[str, float]]:
        """KL(pi_A || pi_L), with gradient into the learner only."""
        kl = categorical_kl(batch.behaviour_logits.detach(), logits).mean()
        return self.learner_kl_coef * kl, {"train/learner_actor_kl": kl.item()}

    def _publish_target(self) -> None:
        """Only the learner's target: the acting copy follows the distilled actor, not the learner."""
        self.target_policy.load_state_dict(self._snapshot(self.learner))

    # ------------------------------------------------------------------ distillation pacing
    def _dprl(self) -> float:
        learned = self._learner.work.total_items
        return self._distiller.work.total_items / learned if learned else float("inf")

    def _distill_may_step(self) -> bool:
        return self.target_dprl is None or self._dprl() < self.target_dprl

    def _after_learner_update(self) -> None:
        """Without distill threads (synchronous, or N_D = 0), distill inline up to the DpRL; with them,
        wait while they are behind."""
        if not self.async_learner or self.n_distill_workers == 0:
            target = _SYNC_DPRL if self.target_dprl is None else self.target_dprl
            while self._dprl() < target and self._distiller.step():
                pass
            return
        if self.target_dprl is None:
            return
        while (
            self._dprl() < self.target_dprl and not self._learner.stopping and self._distiller.error is None
        ):
            time.sleep(0.001)

    def _after_distill_step(self, count: int) -> None:
        if count % self.actor_update_interval == 0:
            self._offer_actor()

    def _offer_actor(self) -> None:
        """Publish the actor to the acting copy, with the learner's PopArt statistics.

        The actor's value head learns the learner's normalised values, so it maps back to returns
        (for bootstrapping at time limits) with the learner's statistics.
        """
        with self._params_lock:
            for name in ("mu", "nu", "count"):
                getattr(self.policy.value_net, name).copy_(getattr(self.learner.value_net, name))
        self._offer_acting(self._snapshot(self.policy))

    # ------------------------------------------------------------------ logging
    def dump_logs(self, iteration: int = 0) -> None:
        for key, value in self._distiller.stats.pop().items():
            self.logger.record(key, value)
        _, distill_sps, _ = self._distiller.work.pop()
        self.logger.record("time/distill_sps", distill_sps)
        self.logger.record("time/learner_paced", self._learner.paced.pop()[2])  # waiting for distillation
        self.logger.record("train/dprl_ratio", self._dprl() if self._learner.work.total_items else 0.0)
        super().dump_logs(iteration)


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
