"""The SB3 shell that VMPO and ALD share: SB3's learn loop over the acting source, the learner and its parts.

The acting copy steps a VecEnv for ``n_steps`` (or an actor pool sends whole trajectories) and hands each
rollout to the learner loop: inline, or a thread fed by a bounded queue, so that acting and learning
overlap. The loop runs the runner pass and the objective's updates; the parts beside it (ALD's
distillation) start, stop, log and resume with it. Saves hold every parameter update off, and
``save_replay_buffer`` writes what an exact resume needs.
"""

from __future__ import annotations

import copy
import random
import threading
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch as th
from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback
from stable_baselines3.common.vec_env import VecEnv

from sb3_ald.acting import Acting, main_env, make_acting
from sb3_ald.acting.pool import env_spec
from sb3_ald.acting.vecenv import close_env
from sb3_ald.actor import ActorSpec
from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.channel import ParameterChannel, snapshot
from sb3_ald.distillation import Part
from sb3_ald.distributions import make_distribution
from sb3_ald.learning.loop import LearnerLoop
from sb3_ald.learning.objective import Objective
from sb3_ald.learning.runner import Runner
from sb3_ald.observations import check_observation_space
from sb3_ald.policies import RecurrentSequencePolicy
from sb3_ald.threads import AUTO, intra_op_threads, learner_thread_pays, torch_threads

SelfAlgorithm = TypeVar("SelfAlgorithm", bound="LearnerAlgorithm")


_LOG_EVERY_ENV_STEPS = 10_000


def _close_progress_bars(callback: BaseCallback) -> None:
    """Close the bars of SB3's ProgressBarCallbacks in a callback tree, as training would on its end."""
    for child in getattr(callback, "callbacks", []):
        _close_progress_bars(child)
    if isinstance(callback, ProgressBarCallback) and getattr(callback, "pbar", None) is not None:
        callback.pbar.close()


class LearnerAlgorithm(OnPolicyAlgorithm):
    """The SB3 shell of VMPO and ALD: the learn loop over acting, the learner and the parts beside it.

    A subclass sets the settings as attributes (``n_steps``, ``batch_size``, ``actors``, ...), builds the
    policy (and a separate ``learner``, if it has one), then calls :meth:`_setup_learner_loop`, which
    builds the acting and target copies, the runner, the channel and the learner loop, and takes the
    objective from :meth:`_make_objective`. Acting goes over a VecEnv (``actors="vecenv"``) or through an
    actor pool; saves hold every update off (:meth:`_consistent`); ``save_replay_buffer`` writes what an
    exact resume needs.
    """

    policy: RecurrentSequencePolicy
    #: a separate model that trains and never acts (ALD's GTrXL); None: the policy trains itself
    learner: RecurrentSequencePolicy | None = None
    #: the objective's modules, saved with the model by these attribute names
    objective_modules: tuple[str, ...] = ()
    objective: Objective
    # set by the subclass
    n_steps: int
    batch_size: int
    queue_size: int
    target_update_interval: int
    async_learner: bool | str
    actors: str
    n_actors: int
    max_actor_restarts: int
    actor_runtime: Any
    ray_actor_options: dict[str, Any] | None = None  # what models saved before the setting existed load with
    torch_threads: int | str = AUTO  # what models saved before the setting existed load with
    noise_hold: int = 1  # likewise

    def _make_objective(self) -> Objective:
        """The learner's objective, built once the models and the runner are."""
        raise NotImplementedError

    # ------------------------------------------------------------------ setup, save, load
    def _setup_learner_loop(self) -> None:
        """The parts that are rebuilt rather than saved: model copies, runner, objective, learner loop."""
        # The acting copy belongs to the acting thread, the target copy to the learner thread; both
        # are V-MPO's target network, refreshed together from the online model.
        self.acting_policy = self._frozen_copy(self.policy)
        self.target_policy = self._frozen_copy(self.learner_model)
        # A learner that never acts carries its whole memory; an acting one only its critic's (Asymm. AC).
        whole_state = self.learner_model is not self.policy
        critic_memory = self.target_policy.split_state(self.target_policy.initial_state(1))[1] is not None
        self.runner = Runner(
            self.target_policy, whole_state, enabled=whole_state or self.use_vtrace or critic_memory
        )
        self._params_lock = threading.RLock()  # held while parameters change, and while saving them
        self.objective = self._make_objective()
        self.learner_loop = LearnerLoop(
            self.runner.prepare,
            self._learner_update,
            self.batch_size,
            self.queue_size,
            self._after_learner_update,
        )
        self.channel = ParameterChannel()  # the acting copy's next parameters
        self._acting_version = 0
        self._fresh_memories = True  # the acting and runner memories start afresh at the next learn()
        self.acting: Acting = make_acting(
            self.actors,
            self.acting_policy,
            self.device,
            self.channel,
            self._check_workers,
            self._actor_spec,
            self.max_actor_restarts,
            self.seed,
            self.ray_actor_options,
            self.noise_hold,
        )
        self.parts: list[Part] = []  # what runs beside the learner (ALD: distillation)

    @staticmethod
    def _frozen_copy(policy: RecurrentSequencePolicy) -> RecurrentSequencePolicy:
        clone = copy.deepcopy(policy)
        clone.optimizer = None  # type: ignore[assignment]
        return clone.requires_grad_(False)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            *self.objective_modules,
            "acting_policy",
            "target_policy",
            "runner",
            "objective",
            "learner_loop",
            "_params_lock",
            "channel",
            "acting",
            "_fresh_memories",
            "parts",
            "learner",
            *(name for name, value in vars(self).items() if any(value is part for part in self.parts)),
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        learner = [] if self.learner is None else ["learner", "learner.optimizer"]
        return ["policy", "policy.optimizer", *self.objective_modules, *learner], []

    def set_parameters(
        self,
        load_path_or_dict: str | dict[str, Any],
        exact_match: bool = True,
        device: th.device | str = "auto",
    ) -> None:
        with self._consistent():
            super().set_parameters(load_path_or_dict, exact_match, device)
        self._publish_loaded()
        self._refresh_acting_policy()

    def _publish_loaded(self) -> None:
        """Refresh the copies from freshly set parameters: the target, and the acting copy (the target
        itself without a separate learner; else the policy as loaded, whose PopArt statistics follow the
        learner's at its next publish, so that loading touches only what it loads)."""
        self._publish_target()
        if self.learner is not None:
            self.channel.publish(lambda: self._snapshot(self.policy))

    @contextmanager
    def _consistent(self) -> Iterator[None]:
        """Hold every parameter update off, at a step boundary: what saves and snapshots take."""
        with ExitStack() as stack:
            for part in self.parts:
                stack.enter_context(part.consistent())
            stack.enter_context(self._params_lock)
            yield

    def get_parameters(self) -> dict[str, dict]:
        with self._consistent():
            return copy.deepcopy(super().get_parameters())

    def save(self, *args: Any, **kwargs: Any) -> None:
        """SB3's save of a consistent snapshot: no worker thread can half-update what it writes."""
        with self._consistent():
            super().save(*args, **kwargs)

    # ------------------------------------------------------------------ exact resume
    def save_replay_buffer(self, path: str | Path) -> None:
        """Save what ``save`` leaves out and an exact resume needs, as SB3's off-policy algorithms do.

        That is the learner's trajectories waiting for a full batch, the runner's memory per env, the
        acting copy, its recurrent state and version, the target network and the RNG states (and ALD's
        replay and pacing counters). ``load(path, env, force_reset=False)`` then
        ``load_replay_buffer`` continues a run as if it had never stopped; call it between
        ``learn()`` calls.
        """
        with self._consistent():
            state = self._resume_state()
        th.save(state, _with_suffix(path))

    def load_replay_buffer(self, path: str | Path) -> None:
        """Restore what :meth:`save_replay_buffer` wrote, into a model of the same settings."""
        state = th.load(_with_suffix(path), map_location=self.device, weights_only=False)
        with self._consistent():
            self._load_resume_state(state)
        self._fresh_memories = False

    def _resume_state(self) -> dict[str, Any]:
        return {
            **{key: value for part in self.parts for key, value in part.state_dict().items()},
            **self.acting.state_dict(),
            "learner": self.learner_loop.state_dict(),
            "runner_states": self.runner.state_dict(),
            "acting_policy": self.acting_policy.state_dict(),
            "acting_version": self._acting_version,
            "published": self.channel.latest,
            "target_policy": self.target_policy.state_dict(),
            "rng": {
                "torch": th.get_rng_state(),
                "numpy": np.random.get_state(),  # noqa: NPY002 (the global generator SB3 seeds)
                "random": random.getstate(),
            },
        }

    def _load_resume_state(self, state: dict[str, Any]) -> None:
        self.learner_loop.load_state_dict(state["learner"])
        self.runner.load_state_dict(state["runner_states"])
        self.acting.load_state_dict(state)
        self.acting_policy.load_state_dict(state["acting_policy"])
        self._acting_version, self.channel.latest = state["acting_version"], state["published"]
        self.target_policy.load_state_dict(state["target_policy"])
        th.set_rng_state(state["rng"]["torch"])
        np.random.set_state(state["rng"]["numpy"])  # noqa: NPY002
        random.setstate(state["rng"]["random"])
        for part in self.parts:
            part.load_state_dict(state)

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        check_spaces(env, self)
        env, self.n_actors = main_env(self.actors, env, self.n_actors, self.seed)
        super().set_env(env, force_reset)  # type: ignore[arg-type]
        self._fresh_memories = True

    # ------------------------------------------------------------------ the loop
    def learn(
        self: SelfAlgorithm,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = None,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfAlgorithm:
        """Act and learn for ``total_timesteps`` env steps.

        ``log_interval`` counts rollouts between log dumps; None dumps about every
        10,000 env steps, whatever the number of envs (a rollout is ``n_steps`` per env).
        TensorBoard runs are named ``tb_log_name`` (default: the class's name, ``VMPO`` or ``ALD``) ``_<n>``.
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name or type(self).__name__, progress_bar
        )
        if log_interval is None:
            n_envs = self.acting.n_streams(self.env, self.n_actors)  # type: ignore[arg-type]
            log_interval = max(1, round(_LOG_EVERY_ENV_STEPS / (self.n_steps * n_envs)))
        callback.on_training_start(locals(), globals())
        assert self.env is not None
        try:
            with torch_threads(self.intra_op_threads):
                self._learn_loop(total_timesteps, callback, log_interval)
        except BaseException:
            _close_progress_bars(callback)  # else tqdm complains as the interpreter shuts down
            raise
        self._check_workers()
        callback.on_training_end()
        return self

    def _learn_loop(self, total_timesteps: int, callback: BaseCallback, log_interval: int) -> None:
        assert self.env is not None
        iteration = 0
        try:
            self._start_workers()  # inside: actors that fail to start must not leave the learner running
            while self.num_timesteps < total_timesteps:
                rollout = self.collect_rollouts(self.env, callback, self.n_steps)
                if rollout is None:
                    break
                self._submit(rollout)
                iteration += 1
                self._update_current_progress_remaining(self.num_timesteps, total_timesteps)
                if iteration % log_interval == 0:
                    self.dump_logs(iteration)
            self._finish_workers()
            if iteration % log_interval or iteration == 0:  # every learn() logs, however short
                self.dump_logs(iteration)
        finally:
            self._stop_workers()

    def _setup_learn(
        self, total_timesteps: int, callback: MaybeCallback, *args: Any
    ) -> tuple[int, BaseCallback]:
        if self.env is not None and self.env.num_envs > 1:
            # load(path, env) hands a VecEnv to the constructor before it knows of the pool
            env, self.n_actors = main_env(self.actors, self.env, self.n_actors, self.seed)
            self.env = env  # type: ignore[assignment]
            self.n_envs = self.env.num_envs
        result = super()._setup_learn(total_timesteps, callback, *args)
        assert self.env is not None
        n_streams = self.acting.n_streams(self.env, self.n_actors)
        if self._fresh_memories or self.runner.n_envs != n_streams:
            self.acting.reset(n_streams)
            self.runner.reset(n_streams)
            self._fresh_memories = False
        return result

    def _start_workers(self) -> None:
        for part in self.parts:
            part.start()
        if self.learns_in_thread:
            self.learner_loop.start()
        assert self.env is not None
        self._refresh_acting_policy()
        self.acting.start(self.env, self.n_actors, (self._acting_version, self.acting_policy.state_dict()))

    def _finish_workers(self) -> None:
        """A ``learn()`` that ends normally trains on every rollout it counted before it returns."""
        self.acting.stop()
        if self.learns_in_thread:
            self.learner_loop.drain()

    def _stop_workers(self) -> None:
        try:
            for part in self.parts:  # first: a learner that waits on a part is woken
                part.stop()
        finally:  # a Ctrl-C while waiting for a part's thread still stops the actors and the learner
            try:
                self.acting.stop()
            finally:
                self.learner_loop.stop()

    def _check_workers(self) -> None:
        """Re-raise what failed in a worker thread."""
        self.learner_loop.check()
        for part in self.parts:
            part.check()

    def _submit(self, rollout: TrajectoryBatch) -> None:
        for part in self.parts:
            part.check()
        if self.learns_in_thread:
            self.learner_loop.put(rollout)
        else:
            self.learner_loop.feed(rollout)

    def close(self) -> None:
        """Stop the worker threads and any actors, and close the envs (and their subprocesses)."""
        self._stop_workers()
        if self.env is not None:
            close_env(self.env)

    # ------------------------------------------------------------------ acting
    def _refresh_acting_policy(self) -> None:
        """Swap in the newest published parameters, between rollouts (never a half-written copy)."""
        self._acting_version = self.channel.refresh(self.acting_policy, self._acting_version)

    def collect_rollouts(  # type: ignore[override]
        self, env: VecEnv, callback: BaseCallback, n_rollout_steps: int
    ) -> TrajectoryBatch | None:
        """The acting source's next batch, with the newest published parameters in the acting copy;
        None if a callback stopped training. ``env`` is ``self.env``, as SB3 passes it."""
        self._refresh_acting_policy()
        return self.acting.collect(self, callback, n_rollout_steps)

    def _actor_spec(self, env: VecEnv) -> ActorSpec:
        """What each actor of a pool is made of, for the main env ``env``."""
        return ActorSpec(
            env_spec(env, self.actors),
            self.policy_class,  # type: ignore[arg-type]
            self.policy_kwargs,
            self.observation_space,
            self.action_space,  # type: ignore[arg-type]
            self.n_steps,
            self.actor_runtime,
            self.noise_hold,
        )

    # ------------------------------------------------------------------ learning (learner thread)
    @property
    def learner_model(self) -> RecurrentSequencePolicy:
        """The model V-MPO trains: the separate learner where there is one (ALD's), else the policy."""
        return self.policy if self.learner is None else self.learner

    @property
    def learns_in_thread(self) -> bool:
        """Whether the learner runs in its own thread: ``async_learner``, or for ``"auto"`` what this machine
        runs faster (:func:`~sb3_ald.threads.learner_thread_pays`)."""
        if self.async_learner == AUTO:
            return learner_thread_pays(self.actors, self.device, self.batch_size * self.n_steps)
        return bool(self.async_learner)

    @property
    def intra_op_threads(self) -> int:
        """Torch's intra-op threads while ``learn()`` runs: ``torch_threads``, or for ``"auto"`` a share of
        the cores between the threads that run torch at once (acting, the learner, the parts' workers)."""
        if self.torch_threads != AUTO:
            return int(self.torch_threads)
        working = 1 + int(self.learns_in_thread) + sum(part.n_threads for part in self.parts)
        return intra_op_threads(working)

    @property
    def acting_version(self) -> int:
        """The version of the published parameters the acting copy holds (0: those it was built with)."""
        return self._acting_version

    @property
    def n_updates(self) -> int:
        """Learner updates (gradient steps) applied so far, over every ``learn()`` (saved with the model)."""
        return self._n_updates

    def _learner_update(self, batch: TrajectoryBatch) -> None:
        """The objective's update on one batch, at the learning rate of the current progress."""
        for part in self.parts:
            part.before_update(batch)
        self.objective.update(batch, self.lr_schedule(self._current_progress_remaining))

    def _count_update(self) -> None:
        self._n_updates += 1

    def _after_learner_step(self) -> None:
        """After each applied gradient step: the target's refresh, then the parts' hooks."""
        if self._n_updates % self.target_update_interval == 0:
            self._publish_target()
        for part in self.parts:
            part.after_step()

    def _after_learner_update(self) -> None:
        """Runs after each update, outside the learner's timed work (ALD: distillation pacing)."""
        for part in self.parts:
            part.after_update()

    def _snapshot(self, model: RecurrentSequencePolicy) -> dict[str, th.Tensor]:
        with self._params_lock:
            return snapshot(model)

    def _publish_target(self) -> None:
        """Copy the online model into the target network; without a separate learner the acting copy is
        that network too (with one, the acting copy follows the distilled actor instead)."""
        if self.learner is not None:
            self.target_policy.load_state_dict(self._snapshot(self.learner))
            return

        def refreshed_target() -> dict[str, th.Tensor]:
            params = self._snapshot(self.learner_model)
            self.target_policy.load_state_dict(params)
            return params

        self.channel.publish(refreshed_target)

    # ------------------------------------------------------------------ logging
    def dump_logs(self, iteration: int = 0) -> None:
        for key, value in self.objective.stats.pop().items():
            self.logger.record(key, value)
        _, learner_sps, _ = self.learner_loop.work.pop()
        _, _, learner_starved = self.learner_loop.starved.pop()
        self.acting.record(self.logger)
        self.logger.record("time/learner_sps", learner_sps)
        self.logger.record("time/learner_idle", learner_starved)  # waiting for data, as the paper counts it
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
        self.logger.record("train/skipped_updates", self.objective.skipped)
        for part in self.parts:
            part.record(self.logger)
        super().dump_logs(iteration)


def _with_suffix(path: str | Path) -> Path:
    path = Path(path)
    return path if path.suffix else path.with_suffix(".pt")


def check_spaces(env: Any, algo: object) -> None:
    """Refuse, before anything starts, the spaces no policy here can take (with what is accepted)."""
    name = type(algo).__name__
    check_observation_space(env.observation_space, name)
    try:
        make_distribution(env.action_space)
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from None
