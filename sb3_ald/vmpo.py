"""VMPO: V-MPO with V-trace and PopArt, one model that acts and learns (the paper's baselines).

``VMPO("LstmPolicy", env)`` is the LSTM baseline, ``"GTrXLPolicy"`` the GTrXL one and
``"AsymmetricPolicy"`` the Asymm. AC one. The acting copy of the model steps the envs for
``n_steps`` and hands the trajectory batch to the learner, by default a thread fed through a
bounded queue so acting and learning overlap. The acting copy is V-MPO's target network: it is
refreshed from the online model every ``target_update_interval`` updates, by swapping in a whole
state dict between two rollouts. ALD subclasses this class and reuses its loop.

With ``actors="processes"`` or ``"ray"`` an actor pool produces the trajectories instead: one actor
process per env, each at batch 1 with its own copy of the acting model (the paper's setup), and
the main process turns what arrives into the same trajectory batches, firing the callbacks once
per env step.
"""

from __future__ import annotations

import copy
import os
import random
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import gymnasium as gym
import numpy as np
import torch as th
from gymnasium import spaces
from stable_baselines3.common.callbacks import BaseCallback, ProgressBarCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, MaybeCallback, Schedule
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

from sb3_ald.actor import ActorSpec, Trajectory
from sb3_ald.actor_pool import ACTOR_KINDS, preloaded_start_method
from sb3_ald.actor_runtimes import RuntimeFactory, check_actor_latency, check_runtime
from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.channel import ParameterChannel
from sb3_ald.checks import check_fraction, check_int, check_positive, check_rate
from sb3_ald.distillation import Part
from sb3_ald.distributions import env_actions, make_distribution
from sb3_ald.learner import LearnerLoop
from sb3_ald.learning.objective import VMPOObjective
from sb3_ald.learning.runner import Runner
from sb3_ald.non_finite import NonFiniteWarning
from sb3_ald.observations import (
    assign_obs,
    check_observation_space,
    index_obs,
    obs_as_tensor,
    obs_zeros,
)
from sb3_ald.policies import (
    POLICY_ALIASES,
    AsymmetricPolicy,
    GTrXLPolicy,
    LstmPolicy,
    RecurrentSequencePolicy,
    index_state,
)
from sb3_ald.pool_acting import PoolActing, env_spec, pool_env
from sb3_ald.preset import constructor_kwargs, load_preset, normalize_kwargs, wrapper_class
from sb3_ald.processes import exit_if_reimporting_main, subproc_vec_env
from sb3_ald.ray_pool import check_ray_installed
from sb3_ald.registry import register_envs
from sb3_ald.stats import Throughput

SelfVMPO = TypeVar("SelfVMPO", bound="VMPO")
_ENV_DIED = (EOFError, BrokenPipeError, ConnectionResetError)


_LOG_EVERY_ENV_STEPS = 10_000
_ACTION_SPACES = (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary, spaces.Box)


def _close_progress_bars(callback: BaseCallback) -> None:
    """Close the bars of SB3's ProgressBarCallbacks in a callback tree, as training would on its end."""
    for child in getattr(callback, "callbacks", []):
        _close_progress_bars(child)
    if isinstance(callback, ProgressBarCallback) and getattr(callback, "pbar", None) is not None:
        callback.pbar.close()


def default_n_envs() -> int:
    """4 envs per CPU core, between 8 and 30 (the paper's N_A)."""
    return min(30, max(8, 4 * (os.cpu_count() or 2)))


class VMPO(OnPolicyAlgorithm):
    """V-MPO (Song et al., 2019) with V-trace (Espeholt et al., 2018) and PopArt (Hessel et al., 2019).

    :param policy: "LstmPolicy", "GTrXLPolicy", "AsymmetricPolicy" or a policy class.
    :param env: an env id (then ``n_envs`` envs in a ``vec_env_cls``: by default a SubprocVecEnv whose
        workers fork from a server that imported torch and SB3 once, so they start in milliseconds and
        share its memory), a gym env or a VecEnv. With an actor pool, an env id or an env made by
        ``gym.make`` (each actor makes its own from the env's spec).
    :param learning_rate: Adam's learning rate for the model and the duals, or a schedule.
    :param n_steps: T_U, steps per env per trajectory.
    :param batch_size: trajectories per learner update.
    :param gamma: discount factor.
    :param n_envs: envs to build when ``env`` is an id (the paper's N_A = 30, which its presets set);
        with an actor pool, the number of actors (a VecEnv of several envs as ``env``, as rl-zoo3
        passes, gives its count). None: 4 per CPU core, between 8 and 30 (8 on two cores).
    :param vec_env_cls: VecEnv class for an env id.
    :param target_update_interval: K_L, learner updates (gradient steps) between refreshes of the target
        (acting) copy.
    :param n_epochs: gradient steps on each batch (1 in the paper, whose budgets are billions of env
        steps). Small budgets need more: V-MPO's trust region to the target network, whose logits the
        batch carries, keeps the reused batch from pulling the policy too far, as PPO's clipping does.
    :param use_vtrace: correct the returns for the acting copy's lag with V-trace (rho_bar = c_bar = 1):
        rho = pi_target / pi_behaviour, with pi_target the target network's policy, computed in a runner
        pass over each rollout (which also bootstraps time limits with the target network's values);
        V-MPO's trust region then holds the online policy to pi_target. Without it the returns are
        plain n-step returns and the trust region is to the behaviour policy.
    :param vtrace_lambda: V-trace's lambda (rlax's ``lambda_``), which scales its traces: 1 (the paper's)
        bootstraps each step's target only at the end of the trajectory (n-step returns up to T_U);
        less mixes in shorter returns, TD(lambda)-style, whose lower variance small budgets need (as
        PPO's GAE lambda).
    :param estep_importance_weights: weight V-MPO's E-step by ``min(1, pi_target / pi_behaviour)``, where
        the runner pass gives pi_target (with V-trace, and always in ALD): the fitted target is then the
        target network's policy reweighted by the advantages, not the behaviour policy's. For ALD, whose
        behaviour policy is the actor that trails its learner (on I-Maze 9 it changed nothing).
    :param dual_learning_rate: Adam's learning rate for the duals eta and alpha; None: ``learning_rate``
        (the paper's). A few thousand updates (small budgets) move them too little at the model's rate for
        the temperature to follow the advantages' scale, as acme's MPO agents give the duals their own rate.
    :param initial_eta: initial temperature.
    :param initial_alpha: initial KL multiplier (the paper sweeps 0.1, 0.5, 1, 5).
    :param eps_eta: temperature constraint.
    :param eps_alpha: KL constraint (discrete action spaces).
    :param eps_alpha_mean: KL constraint on a Gaussian policy's mean (Box actions; V-MPO's decoupled
        trust region, each part with its own multiplier).
    :param eps_alpha_cov: KL constraint on a Gaussian policy's covariance (Box actions).
    :param top_fraction: fraction of the batch's advantages V-MPO keeps (the top half).
    :param vf_coef: weight of the (PopArt-normalised) value loss.
    :param ent_coef: weight of an entropy bonus on the learner's policy, as in SB3's PPO; 0 (the paper's, and
        V-MPO's: its KL trust region alone keeps the policy from moving too far per step). At small budgets a
        policy can turn deterministic on a guess and stop exploring (MiniGrid's memory task); the bonus holds
        it back.
    :param max_grad_norm: gradient clipping; None disables it, as in the paper.
    :param async_learner: learn in a thread fed by a bounded queue (acting and learning overlap);
        False runs each update inline, deterministically for a fixed seed.
    :param queue_size: rollouts the learner queue holds before the actors wait.
    :param actors: who steps the envs. ``"vecenv"``: the acting copy in the main process, batched over
        a VecEnv. ``"processes"``: ``n_envs`` actor processes (forkserver, else spawn), one env and one
        acting copy each, at batch 1. ``"ray"``: the same actors as Ray actors on the cluster that
        ``ray.init()`` connected (or ``address="auto"``); needs the extra ``sb3-ald[ray]``. With a pool
        the model's own env (``get_env()``, what callbacks see) is one env in the main process that
        never steps during training, and ``on_step`` runs once per env step.
    :param max_actor_restarts: how many dead actors (env exception, killed process) a pool replaces
        over one ``learn()`` before it raises.
    :param actor_runtime: what an actor process or Ray actor acts with (:mod:`sb3_ald.actor_runtimes`):
        ``"auto"`` (numpy where it can run the policy, the fastest at batch 1; else torch), ``"numpy"``,
        ``"torch"``, or a picklable factory ``(policy, seed) -> runtime``. Batched acting uses torch.
    :param actor_latency_budget_us: the paper's T_actor: if given, the actor's p99 latency of one
        acting step at batch 1 (that runtime, without the env) is measured on this machine when the
        model is set up, and a model whose actor cannot meet the budget is refused.
    :param stats_window_size: episodes the ``rollout/`` means are taken over (SB3's).
    :param tensorboard_log: folder of the TensorBoard runs (None: no TensorBoard).
    :param policy_kwargs: the policy's constructor arguments (``lstm_hidden_size``, ``d_model``, ...).
    :param verbose: 0 quiet, 1 the log table (about every 10,000 env steps), 2 debug.
    :param seed: seed of the random generators (torch, numpy, the envs, the actors).
    :param device: "cpu", "cuda" or "auto" (the learner's device; actors act on the CPU).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = POLICY_ALIASES
    policy: RecurrentSequencePolicy
    #: a separate model that trains and never acts (ALD's GTrXL); None: the policy trains itself
    learner: RecurrentSequencePolicy | None = None
    preset_families: ClassVar[tuple[tuple[type, str | None], ...]] = (
        (AsymmetricPolicy, "asymmetric"),
        (GTrXLPolicy, "vmpo_gtrxl"),
        (LstmPolicy, "vmpo"),
    )
    # what models saved before these settings existed load with
    vtrace_lambda: float = 1.0
    dual_learning_rate: float | None = None
    estep_importance_weights: bool = False

    def __init__(
        self,
        policy: str | type[RecurrentSequencePolicy],
        env: GymEnv | str | None,
        learning_rate: float | Schedule = 1e-4,
        n_steps: int = 20,
        batch_size: int = 64,
        gamma: float = 0.99,
        n_envs: int | None = None,
        vec_env_cls: type[VecEnv] | None = None,
        target_update_interval: int = 10,
        n_epochs: int = 1,
        use_vtrace: bool = True,
        vtrace_lambda: float = 1.0,
        estep_importance_weights: bool = False,
        dual_learning_rate: float | None = None,
        initial_eta: float = 1.0,
        initial_alpha: float = 1.0,
        eps_eta: float = 0.1,
        eps_alpha: float = 0.004,
        eps_alpha_mean: float = 0.01,
        eps_alpha_cov: float = 5e-5,
        top_fraction: float = 0.5,
        vf_coef: float = 0.5,
        ent_coef: float = 0.0,
        max_grad_norm: float | None = None,
        async_learner: bool = True,
        queue_size: int = 4,
        actors: str = "vecenv",
        max_actor_restarts: int = 10,
        actor_runtime: str | RuntimeFactory = "auto",
        actor_latency_budget_us: float | None = None,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ) -> None:
        if isinstance(policy, str) and policy not in self.policy_aliases:
            raise ValueError(
                f"policy must be one of {sorted(self.policy_aliases)} or a policy class, got {policy!r}"
            )
        n_envs = default_n_envs() if n_envs is None else n_envs
        check_rate("learning_rate", learning_rate)
        for name, value in (
            ("n_steps", n_steps),
            ("batch_size", batch_size),
            ("n_envs", n_envs),
            ("target_update_interval", target_update_interval),
            ("n_epochs", n_epochs),
            ("queue_size", queue_size),
        ):
            check_int(name, value, 1)
        check_fraction("gamma", gamma)
        check_fraction("vtrace_lambda", vtrace_lambda)
        check_fraction("top_fraction", top_fraction, allow_zero=False)
        for name, value in (
            ("initial_eta", initial_eta),
            ("initial_alpha", initial_alpha),
            ("eps_eta", eps_eta),
            ("eps_alpha", eps_alpha),
            ("eps_alpha_mean", eps_alpha_mean),
            ("eps_alpha_cov", eps_alpha_cov),
        ):
            check_positive(name, value)
        check_positive("vf_coef", vf_coef, allow_zero=True)
        check_positive("ent_coef", ent_coef, allow_zero=True)
        for name, value in (
            ("dual_learning_rate", dual_learning_rate),
            ("max_grad_norm", max_grad_norm),
            ("actor_latency_budget_us", actor_latency_budget_us),
        ):
            check_positive(name, value, allow_none=True)
        if actors not in ACTOR_KINDS:
            raise ValueError(f"actors must be one of {ACTOR_KINDS}, got {actors!r}")
        check_int("max_actor_restarts", max_actor_restarts, 0)
        if actors == "ray":
            check_ray_installed()
        if isinstance(env, str):
            probe = gym.make(env)
            _check_spaces(probe, self)
            probe.close()
        elif env is not None:
            _check_spaces(env, self)
        self.n_actors = n_envs
        built: VecEnv | None = None  # the envs this constructor starts: closed if it then fails
        if actors != "vecenv":
            if vec_env_cls is not None:
                raise ValueError(f"vec_env_cls applies to actors='vecenv' only, got actors={actors!r}")
            if env is not None:
                env, self.n_actors = pool_env(env, actors, n_envs, seed)
        elif isinstance(env, str):
            env = built = _make_envs(env, n_envs, seed, vec_env_cls)
        try:
            super().__init__(
                policy,
                env,
                learning_rate=learning_rate,
                n_steps=n_steps,
                gamma=gamma,
                gae_lambda=1.0,
                ent_coef=ent_coef,
                vf_coef=vf_coef,
                max_grad_norm=max_grad_norm or 0.0,
                use_sde=False,
                sde_sample_freq=-1,
                stats_window_size=stats_window_size,
                tensorboard_log=tensorboard_log,
                policy_kwargs=policy_kwargs,
                verbose=verbose,
                seed=seed,
                device=device,
                _init_setup_model=False,
                supported_action_spaces=_ACTION_SPACES,
            )
            self.batch_size = batch_size
            self.target_update_interval = target_update_interval
            self.n_epochs = n_epochs
            self.use_vtrace = use_vtrace
            self.vtrace_lambda = vtrace_lambda
            self.estep_importance_weights = estep_importance_weights
            self.dual_learning_rate = dual_learning_rate
            self.initial_eta = initial_eta
            self.initial_alpha = initial_alpha
            self.eps_eta = eps_eta
            self.eps_alpha = eps_alpha
            self.eps_alpha_mean = eps_alpha_mean
            self.eps_alpha_cov = eps_alpha_cov
            self.top_fraction = top_fraction
            self.max_grad_norm = max_grad_norm
            self.async_learner = async_learner
            self.queue_size = queue_size
            self.actors = actors
            self.max_actor_restarts = max_actor_restarts
            self.actor_runtime = actor_runtime
            self.actor_latency_budget_us = actor_latency_budget_us
            self._n_updates = 0  # saved with the model, so a loaded model keeps counting
            # saved with the model: whether its policy saw VecNormalize's observations, which export carries
            self.normalized_obs = bool(getattr(self.get_vec_normalize_env(), "norm_obs", False))
            if _init_setup_model:
                self._setup_model()
        except BaseException:
            if built is not None:
                _close_env(built)
            raise

    # ------------------------------------------------------------------ presets
    @classmethod
    def preset_family(cls, policy: str | type[RecurrentSequencePolicy]) -> str:
        """The preset family (``sb3_ald/presets/<family>[_cpu].yml``) of a policy: the first entry of
        ``preset_families`` whose class it is, where a family of None means no preset takes it."""
        policy_class = cls.policy_aliases.get(policy) if isinstance(policy, str) else policy
        for base, family in cls.preset_families:
            if isinstance(policy_class, type) and issubclass(policy_class, base):
                if family is None:
                    break
                return family
        accepted = ", ".join(base.__name__ for base, family in cls.preset_families if family is not None)
        raise ValueError(f"{cls.__name__}'s presets are for {accepted} policies, got policy={policy!r}")

    @classmethod
    def from_preset(cls: type[SelfVMPO], preset: str, env_id: str, **overrides: Any) -> SelfVMPO:
        """A model with a preset's settings for ``env_id``, as ``python -m sb3_ald.train`` builds it.

        :param preset: ``"cpu"`` (what two CPU cores train in minutes) or ``"paper"`` (appendix A).
        :param env_id: an env id; its entry in the preset, else the ``default:`` entry. Ids that rl-zoo3,
            popgym or MiniGrid register are registered first (an ImportError names the extra to install).
        :param overrides: constructor arguments that replace the entry's (``seed``, ``n_envs``, ...).
            The envs are in-process (``DummyVecEnv``, rl-zoo3's default) unless ``vec_env_cls`` says;
            an entry's ``env_wrapper`` and ``normalize`` apply as rl-zoo3 applies them.
            ``policy`` picks the family for VMPO: the LSTM, GTrXL or Asymmetric baseline.
        """
        register_envs(env_id)  # rl-zoo3's NoVel ids, popgym's, MiniGrid's: what the presets have entries for
        hyperparams = load_preset(cls.preset_family(overrides.get("policy", "LstmPolicy")), preset, env_id)
        kwargs = {**constructor_kwargs(hyperparams), **overrides}
        wrapper, normalize = wrapper_class(hyperparams), normalize_kwargs(hyperparams)
        if wrapper is None and normalize is None:
            if kwargs.get("actors", "vecenv") == "vecenv":
                kwargs.setdefault("vec_env_cls", DummyVecEnv)
            return cls(env=env_id, **kwargs)
        env: VecEnv = make_vec_env(
            env_id,
            n_envs=kwargs.pop("n_envs", 1),
            seed=kwargs.get("seed"),
            wrapper_class=wrapper,
            vec_env_cls=kwargs.pop("vec_env_cls", None) or DummyVecEnv,
        )
        if normalize is not None:  # as rl-zoo3 does (an actor pool refuses it, saying so)
            env = VecNormalize(env, **normalize)
        return cls(env=env, **kwargs)

    # ------------------------------------------------------------------ setup, save, load
    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        ).to(self.device)
        check_runtime(self.actor_runtime, self.policy)
        if self.actor_latency_budget_us is not None:
            self.actor_latency = check_actor_latency(
                self.actor_runtime, self.policy, self.observation_space, self.actor_latency_budget_us
            )
        self._setup_learner_loop()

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
        self.objective = VMPOObjective(
            self.learner_model,
            lambda batch: self.runner.start_state(self.learner_model, batch),
            learning_rate=self.lr_schedule(1),
            gamma=self.gamma,
            n_epochs=self.n_epochs,
            use_vtrace=self.use_vtrace,
            vtrace_lambda=self.vtrace_lambda,
            estep_importance_weights=self.estep_importance_weights,
            dual_learning_rate=self.dual_learning_rate,
            initial_eta=self.initial_eta,
            initial_alpha=self.initial_alpha,
            eps_eta=self.eps_eta,
            eps_alpha=self.eps_alpha,
            eps_alpha_mean=self.eps_alpha_mean,
            eps_alpha_cov=self.eps_alpha_cov,
            top_fraction=self.top_fraction,
            vf_coef=self.vf_coef,
            ent_coef=self.ent_coef,
            max_grad_norm=self.max_grad_norm,
            on_step=self._count_update,
            after_step=self._refresh_target_every_interval,
            lock=self._params_lock,
        )
        self.duals, self.dual_optimizer = self.objective.duals, self.objective.dual_optimizer  # saved by name
        self._learner_loop = LearnerLoop(
            self.runner.prepare,
            self._learner_update,
            self.batch_size,
            self.queue_size,
            self._after_learner_update,
        )
        self._acting_time = Throughput()
        self.channel = ParameterChannel()  # the acting copy's next parameters
        self._non_finite = NonFiniteWarning()  # a warning at the first non-finite reward or obs
        self._acting_version = 0
        self._acting_state: Any = None
        self._pool_acting: PoolActing | None = None  # acting through an actor pool, during learn()
        self.parts: list[Part] = []  # what runs beside the learner (ALD: distillation)

    @staticmethod
    def _frozen_copy(policy: RecurrentSequencePolicy) -> RecurrentSequencePolicy:
        clone = copy.deepcopy(policy)
        clone.optimizer = None  # type: ignore[assignment]
        return clone.requires_grad_(False)

    def _excluded_save_params(self) -> list[str]:
        return [
            *super()._excluded_save_params(),
            "duals",
            "dual_optimizer",
            "acting_policy",
            "target_policy",
            "runner",
            "objective",
            "_learner_loop",
            "_acting_time",
            "_params_lock",
            "channel",
            "_acting_state",
            "_pool_acting",
            "_non_finite",
            "parts",
            "learner",
            *(name for name, value in vars(self).items() if any(value is part for part in self.parts)),
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        learner = [] if self.learner is None else ["learner", "learner.optimizer"]
        return ["policy", "policy.optimizer", "duals", "dual_optimizer", *learner], []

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

    def _resume_state(self) -> dict[str, Any]:
        return {
            **{key: value for part in self.parts for key, value in part.state_dict().items()},
            "learner": self._learner_loop.state_dict(),
            "runner_states": self.runner.state_dict(),
            "acting_state": self._acting_state,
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
        self._learner_loop.load_state_dict(state["learner"])
        self.runner.load_state_dict(state["runner_states"])
        self._acting_state = state["acting_state"]
        self.acting_policy.load_state_dict(state["acting_policy"])
        self._acting_version, self.channel.latest = state["acting_version"], state["published"]
        self.target_policy.load_state_dict(state["target_policy"])
        th.set_rng_state(state["rng"]["torch"])
        np.random.set_state(state["rng"]["numpy"])  # noqa: NPY002
        random.setstate(state["rng"]["random"])
        for part in self.parts:
            part.load_state_dict(state)

    def set_env(self, env: GymEnv, force_reset: bool = True) -> None:
        _check_spaces(env, self)
        if self.actors != "vecenv":
            env, self.n_actors = pool_env(env, self.actors, self.n_actors, self.seed)
        super().set_env(env, force_reset)
        self._acting_state = None

    # ------------------------------------------------------------------ the loop
    def learn(
        self: SelfVMPO,
        total_timesteps: int,
        callback: MaybeCallback = None,
        log_interval: int | None = None,
        tb_log_name: str | None = None,
        reset_num_timesteps: bool = True,
        progress_bar: bool = False,
    ) -> SelfVMPO:
        """Act and learn for ``total_timesteps`` env steps.

        ``log_interval`` counts rollouts between log dumps; None dumps about every
        10,000 env steps, whatever the number of envs (a rollout is ``n_steps`` per env).
        TensorBoard runs are named ``tb_log_name`` (default: the class's name, ``VMPO`` or ``ALD``) ``_<n>``.
        """
        total_timesteps, callback = self._setup_learn(
            total_timesteps, callback, reset_num_timesteps, tb_log_name or type(self).__name__, progress_bar
        )
        if log_interval is None:
            n_envs = self.env.num_envs if self.actors == "vecenv" else self.n_actors  # type: ignore[union-attr]
            log_interval = max(1, round(_LOG_EVERY_ENV_STEPS / (self.n_steps * n_envs)))
        callback.on_training_start(locals(), globals())
        assert self.env is not None
        try:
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
        if self.actors != "vecenv" and self.env is not None and self.env.num_envs > 1:
            # load(path, env) hands a VecEnv to the constructor before it knows of the pool
            self.env, self.n_actors = pool_env(self.env, self.actors, self.n_actors, self.seed)
            self.n_envs = 1
        result = super()._setup_learn(total_timesteps, callback, *args)
        n_envs = self.env.num_envs if self.actors == "vecenv" else self.n_actors
        if self._acting_state is None or self.runner.n_envs != n_envs:
            self._acting_state = self.acting_policy.initial_acting_state(n_envs)
            self.runner.reset(n_envs)
        return result

    def _start_workers(self) -> None:
        for part in self.parts:
            part.start()
        if self.async_learner:
            self._learner_loop.start()
        if self.actors != "vecenv":
            self._start_actors()

    def _finish_workers(self) -> None:
        """A ``learn()`` that ends normally trains on every rollout it counted before it returns."""
        self._stop_actors()
        if self.async_learner:
            self._learner_loop.drain()

    def _stop_workers(self) -> None:
        try:
            for part in self.parts:  # first: a learner that waits on a part is woken
                part.stop()
        finally:  # a Ctrl-C while waiting for a part's thread still stops the actors and the learner
            try:
                self._stop_actors()
            finally:
                self._learner_loop.stop()

    def _check_workers(self) -> None:
        """Re-raise what failed in a worker thread."""
        self._learner_loop.check()
        for part in self.parts:
            part.check()

    def _submit(self, rollout: TrajectoryBatch) -> None:
        for part in self.parts:
            part.check()
        if self.async_learner:
            self._learner_loop.put(rollout)
        else:
            self._learner_loop.feed(rollout)

    def close(self) -> None:
        """Stop the worker threads and any actors, and close the envs (and their subprocesses)."""
        self._stop_workers()
        if self.env is not None:
            _close_env(self.env)

    # ------------------------------------------------------------------ acting
    def _refresh_acting_policy(self) -> None:
        """Swap in the newest published parameters, between rollouts (never a half-written copy)."""
        self._acting_version = self.channel.refresh(self.acting_policy, self._acting_version)

    def collect_rollouts(  # type: ignore[override]
        self, env: VecEnv, callback: BaseCallback, n_rollout_steps: int
    ) -> TrajectoryBatch | None:
        """Step the envs with the acting copy for ``n_rollout_steps``; None if a callback stopped training.

        With an actor pool, gather the next trajectories from the actors instead.
        """
        if self._pool_acting is not None:
            return self._collect_from_actors(self._pool_acting, callback)
        self._refresh_acting_policy()
        policy, device, n_envs = self.acting_policy, self.device, env.num_envs
        dist, space = policy.action_dist, self.observation_space
        observations = obs_zeros(space, (n_rollout_steps + 1, n_envs), device)
        episode_starts = th.zeros((n_rollout_steps + 1, n_envs), device=device)
        logits = th.zeros((n_rollout_steps, n_envs, dist.n_params), device=device)
        actions = th.zeros(
            (n_rollout_steps, n_envs, *dist.action_shape), dtype=dist.action_dtype, device=device
        )
        reward_buf, truncation_values = th.zeros((2, n_rollout_steps, n_envs))
        final_observations = obs_zeros(space, (n_rollout_steps, n_envs))
        done_buf, truncation_buf = np.zeros((2, n_rollout_steps, n_envs), dtype=bool)
        state = initial_state = self._acting_state
        callback.on_rollout_start()
        acting_s = 0.0
        for t in range(n_rollout_steps):
            began = time.perf_counter()
            assign_obs(observations, t, self._last_obs)
            episode_starts[t] = th.as_tensor(self._last_episode_starts)
            # no state to reset on most steps: skip the masking then
            starts = episode_starts[t] if self._last_episode_starts.any() else None
            with th.no_grad():
                logits[t], state = policy.act(index_obs(observations, t), starts, state)
                actions[t] = dist.sample(logits[t])
            try:
                new_obs, rewards, dones, infos = env.step(
                    env_actions(self.action_space, actions[t].cpu().numpy())
                )
            except _ENV_DIED as error:
                _close_env(env)
                raise RuntimeError(f"an environment subprocess died: {error!r}") from error
            self.num_timesteps += n_envs
            self._non_finite.check(rewards, new_obs, self.num_timesteps, "env {}")
            acting_s += time.perf_counter() - began
            reward_buf[t] = th.as_tensor(rewards)
            done_buf[t] = dones
            if dones.any():
                truncation_buf[t] = [
                    done and info.get("TimeLimit.truncated", False)
                    for done, info in zip(dones, infos, strict=True)
                ]
            if truncation_buf[t].any():
                for i in np.flatnonzero(truncation_buf[t]):
                    assign_obs(final_observations, (t, i), infos[i]["terminal_observation"])
                truncation_values[t] = self._truncation_values(
                    index_obs(final_observations, t), truncation_buf[t], state
                )

            callback.update_locals(locals())
            if not callback.on_step():
                # The envs moved on and this partial rollout is not trained on: carry on from where the
                # envs are, and restart every memory there (acting, runner, learner) so none of them
                # spans the steps that were dropped.
                self._last_obs, self._last_episode_starts = new_obs, np.ones_like(dones)
                self._acting_state = state
                return None
            self._update_info_buffer(infos, dones)
            self._last_obs, self._last_episode_starts = new_obs, dones
        assign_obs(observations, -1, self._last_obs)
        episode_starts[-1] = th.as_tensor(self._last_episode_starts)
        self._acting_state = state
        self._acting_time.add(acting_s, n_rollout_steps * n_envs)
        callback.update_locals(locals())
        callback.on_rollout_end()
        return TrajectoryBatch(
            observations=observations,
            episode_starts=episode_starts,
            actions=actions,
            rewards=reward_buf.to(device),
            terminations=th.as_tensor(done_buf & ~truncation_buf, device=device),
            truncations=th.as_tensor(truncation_buf, device=device),
            truncation_values=truncation_values.to(device),
            final_observations=obs_as_tensor(final_observations, device),
            behaviour_logits=logits,
            initial_state=initial_state,
            env_ids=th.arange(n_envs),
        )

    def _start_actors(self) -> None:
        """Start an actor pool for this ``learn()`` with the newest acting parameters."""
        assert self.env is not None
        spec = ActorSpec(
            env_spec(self.env, self.actors),
            self.policy_class,  # type: ignore[arg-type]
            self.policy_kwargs,
            self.observation_space,
            self.action_space,  # type: ignore[arg-type]
            self.n_steps,
            self.actor_runtime,
        )
        acting = PoolActing(spec, self.actors, self.n_actors, self.max_actor_restarts, self.seed, self.device)
        self._pool_acting = acting
        self._refresh_acting_policy()
        acting.start((self._acting_version, self.acting_policy.state_dict()))

    def _stop_actors(self) -> None:
        acting, self._pool_acting = self._pool_acting, None
        if acting is not None:
            acting.stop()

    def _collect_from_actors(self, acting: PoolActing, callback: BaseCallback) -> TrajectoryBatch | None:
        """The pool's next batch, its env steps counted by the callbacks; None if one stopped training."""
        callback.on_rollout_start()
        batch = acting.collect(
            lambda: self.channel.latest,
            lambda trajectory: self._on_trajectory(trajectory, callback),
            self._check_workers,
        )
        if batch is not None:
            callback.on_rollout_end()
        return batch

    def _on_trajectory(self, trajectory: Trajectory, callback: BaseCallback) -> bool:
        """Count a trajectory's env steps and run the callbacks on each, with that step's infos."""
        self._acting_time.add(trajectory.cpu_seconds, trajectory.n_steps)
        new_obs, actor = index_obs(trajectory.observations, slice(1, None)), f"actor {trajectory.actor_id}"
        self._non_finite.check(trajectory.rewards, new_obs, self.num_timesteps, actor)
        dones = trajectory.dones
        for t in range(trajectory.n_steps):
            self.num_timesteps += 1
            infos, step_dones = trajectory.infos[t : t + 1], dones[t : t + 1]
            callback.update_locals(
                {
                    "infos": infos,
                    "dones": step_dones,
                    "rewards": trajectory.rewards[t : t + 1],
                    "actions": trajectory.actions[t : t + 1],
                    "new_obs": index_obs(trajectory.observations, slice(t + 1, t + 2)),
                    "actor_id": trajectory.actor_id,
                }
            )
            if not callback.on_step():
                return False
            self._update_info_buffer(infos, step_dones)
        return True

    def _truncation_values(
        self, final_observations: th.Tensor, truncated: np.ndarray, state: Any
    ) -> th.Tensor:
        """The acting copy's value of the final observation of each episode a time limit cut (the
        runner pass replaces them with the target network's, where it runs)."""
        idx = th.as_tensor(np.flatnonzero(truncated))
        values = th.zeros(len(truncated))
        with th.no_grad():
            values[idx] = self.acting_policy.terminal_values(
                obs_as_tensor(index_obs(final_observations, idx), self.device), index_state(state, idx)
            ).cpu()
        return values

    # ------------------------------------------------------------------ learning (learner thread)
    @property
    def learner_model(self) -> RecurrentSequencePolicy:
        """The model V-MPO trains: the separate learner where there is one (ALD's), else the policy."""
        return self.policy if self.learner is None else self.learner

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
        self.objective.update(batch, self.lr_schedule(self._current_progress_remaining))
        for part in self.parts:
            part.learned(batch)

    def _count_update(self) -> None:
        self._n_updates += 1

    def _refresh_target_every_interval(self) -> None:
        if self._n_updates % self.target_update_interval == 0:
            self._publish_target()

    def _after_learner_update(self) -> None:
        """Runs after each update, outside the learner's timed work (ALD: distillation pacing)."""
        for part in self.parts:
            part.after_update()

    def _snapshot(self, model: RecurrentSequencePolicy) -> dict[str, th.Tensor]:
        with self._params_lock:
            return {k: v.detach().clone() for k, v in model.state_dict().items()}

    def _publish_target(self) -> None:
        """Copy the online model into the target network; without a separate learner the acting copy is
        that network too (with one, the acting copy follows the distilled actor instead)."""
        if self.learner is not None:
            self.target_policy.load_state_dict(self._snapshot(self.learner))
            return

        def snapshot() -> dict[str, th.Tensor]:
            params = self._snapshot(self.learner_model)
            self.target_policy.load_state_dict(params)
            return params

        self.channel.publish(snapshot)

    # ------------------------------------------------------------------ logging
    def dump_logs(self, iteration: int = 0) -> None:
        for key, value in self.objective.stats.pop().items():
            self.logger.record(key, value)
        actor_sps, _, _ = self._acting_time.pop()
        _, learner_sps, _ = self._learner_loop.work.pop()
        _, _, learner_starved = self._learner_loop.starved.pop()
        if (acting := self._pool_acting) is not None:
            # the paper's actor SPS: env steps per CPU second of one actor process, and their sum
            actor_sps, actor_sps_sum = acting.rates.pop()
            self.logger.record("time/actor_sps_sum", actor_sps_sum)
            self.logger.record("actors/restarts", acting.pool.restarts)
            self.logger.record("actors/lost_steps", acting.pool.lost_steps)
            for key, value in acting.stats.pop().items():
                self.logger.record(key, value)
        self.logger.record("time/actor_sps", actor_sps)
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


def _check_spaces(env: Any, algo: object) -> None:
    """Refuse, before anything starts, the spaces no policy here can take (with what is accepted)."""
    name = type(algo).__name__
    check_observation_space(env.observation_space, name)
    try:
        make_distribution(env.action_space)
    except ValueError as error:
        raise ValueError(f"{name}: {error}") from None


def _make_envs(env_id: str, n_envs: int, seed: int | None, vec_env_cls: type[VecEnv] | None) -> VecEnv:
    """``n_envs`` envs of an id, in SubprocVecEnv workers forked from the preloaded server by default."""
    spec = gym.spec(env_id)  # the spec, not the id: workers need not have imported what registered it
    if vec_env_cls is None or vec_env_cls is SubprocVecEnv:
        exit_if_reimporting_main()
        return make_vec_env(
            lambda: gym.make(spec),
            n_envs=n_envs,
            seed=seed,
            vec_env_cls=subproc_vec_env,  # type: ignore[arg-type]  (SubprocVecEnv, saying why it failed)
            vec_env_kwargs={"start_method": preloaded_start_method()},
        )
    return make_vec_env(lambda: gym.make(spec), n_envs=n_envs, seed=seed, vec_env_cls=vec_env_cls)


def _close_env(env: VecEnv) -> None:
    """Close a VecEnv; if a worker died, closing politely fails, so terminate what is left."""
    try:
        env.close()
    except Exception:
        for process in getattr(env.unwrapped, "processes", []):
            process.terminate()
            process.join(timeout=5)
