"""VMPO: V-MPO with V-trace and PopArt, one model that acts and learns (the paper's baselines).

``VMPO("LstmPolicy", env)`` is the LSTM baseline, ``"GTrXLPolicy"`` the GTrXL one and
``"AsymmetricPolicy"`` the Asymm. AC one. The acting copy of the model steps the envs for
``n_steps`` and hands the trajectory batch to the learner, by default a thread fed through a
bounded queue so acting and learning overlap. The acting copy is V-MPO's target network: it is
refreshed from the online model every ``target_update_interval`` updates, by swapping in a whole
state dict between two rollouts. The loop is the SB3 shell's (:mod:`sb3_ald.algorithm`); ALD
subclasses this class and adds its learner and distillation to it.

With ``actors="processes"`` or ``"ray"`` an actor pool produces the trajectories instead: one actor
process per env, each at batch 1 with its own copy of the acting model (the paper's setup), and
the main process turns what arrives into the same trajectory batches, firing the callbacks once
per env step.
"""

from __future__ import annotations

import os
from typing import Any, ClassVar, TypedDict, TypeVar

import gymnasium as gym
import torch as th
from gymnasium import spaces
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.policies import BasePolicy
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv, VecEnv, VecNormalize

from sb3_ald.acting import main_env
from sb3_ald.acting.vecenv import close_env
from sb3_ald.actor_pool import ACTOR_KINDS, preloaded_start_method
from sb3_ald.actor_runtimes import RuntimeFactory, check_actor_latency, check_runtime
from sb3_ald.algorithm import LearnerAlgorithm, check_spaces
from sb3_ald.checks import check_fraction, check_int, check_positive, check_rate
from sb3_ald.learning.objective import VMPOObjective
from sb3_ald.learning.ppo import PPOObjective
from sb3_ald.noise import check_noise_hold
from sb3_ald.policies import (
    POLICY_ALIASES,
    AsymmetricPolicy,
    GTrXLPolicy,
    LstmPolicy,
    RecurrentSequencePolicy,
)
from sb3_ald.preset import constructor_kwargs, load_preset, normalize_kwargs, wrapper_class
from sb3_ald.processes import exit_if_reimporting_main, subproc_vec_env
from sb3_ald.ray_pool import check_ray_installed
from sb3_ald.registry import register_envs
from sb3_ald.threads import check_async_learner, check_torch_threads

SelfVMPO = TypeVar("SelfVMPO", bound="VMPO")


_ACTION_SPACES = (spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary, spaces.Box)
OBJECTIVES = ("vmpo", "ppo")  # learner_objective's values
DUAL_CLIP = 3.0  # PPO's bound on a negative advantage's objective, as dual-clip PPO's c (Ye et al., 2020)


class VMPOArguments(TypedDict, total=False):
    """VMPO's arguments after ``policy`` and ``env`` (documented on :class:`VMPO`), which ALD takes too."""

    learning_rate: float | Schedule
    n_steps: int
    batch_size: int
    gamma: float
    n_envs: int | None
    vec_env_cls: type[VecEnv] | None
    target_update_interval: int
    n_epochs: int
    use_vtrace: bool
    vtrace_lambda: float
    estep_importance_weights: bool
    dual_learning_rate: float | None
    initial_eta: float
    initial_alpha: float
    eps_eta: float
    eps_alpha: float
    eps_alpha_mean: float
    eps_alpha_cov: float
    top_fraction: float
    vf_coef: float
    ent_coef: float
    max_grad_norm: float | None
    learner_objective: str
    clip_range: float
    n_minibatches: int
    normalize_advantage: bool
    async_learner: bool | str
    queue_size: int
    torch_threads: int | str
    actors: str
    max_actor_restarts: int
    ray_actor_options: dict[str, Any] | None
    actor_runtime: str | RuntimeFactory
    actor_latency_budget_us: float | None
    noise_hold: int
    stats_window_size: int
    tensorboard_log: str | None
    policy_kwargs: dict[str, Any] | None
    verbose: int
    seed: int | None
    device: th.device | str


def default_n_envs() -> int:
    """4 envs per CPU core, between 8 and 30 (the paper's N_A)."""
    return min(30, max(8, 4 * (os.cpu_count() or 2)))


class VMPO(LearnerAlgorithm):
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
    :param learner_objective: what the learner trains with: ``"vmpo"`` (V-MPO, the paper's) or ``"ppo"``
        (PPO's clipped surrogate to the target network, with V-trace advantages, as IMPALA-style systems
        such as RLlib's APPO do; :class:`~sb3_ald.learning.ppo.PPOObjective`). With PPO, ``n_epochs``
        passes over each batch in ``n_minibatches`` groups of trajectories; V-MPO's own settings (the
        duals, ``eps_*``, ``top_fraction``, ``estep_importance_weights``) do not apply.
    :param clip_range: PPO's clip of the ratio to the target network, ``[1 - clip, 1 + clip]``; a negative
        advantage's objective is also bounded below by 3 A (dual-clip PPO), since the actions are the
        actor's and the target's ratio on them can be huge.
    :param n_minibatches: PPO's gradient steps per pass over a batch, each on a group of its trajectories
        (V-MPO takes one step per pass, on the whole batch).
    :param normalize_advantage: PPO: standardise each minibatch's advantages (mean 0, std 1), as SB3's PPO
        does; else they stay on the scale of PopArt's normalised values, where a small advantage leaves the
        value loss to shape the shared trunk. V-MPO's E-step is invariant to their scale.
    :param async_learner: learn in a thread fed by a bounded queue (acting and learning overlap);
        False runs each update inline, deterministically for a fixed seed. ``"auto"``: inline where updates
        of fewer than 512 agent steps (``batch_size * n_steps``) share two CPU cores or fewer with batched
        acting (``actors="vecenv"``), where it was the faster, else in the thread
        (:func:`sb3_ald.threads.learner_thread_pays`; ``learns_in_thread`` says which).
    :param queue_size: rollouts the learner queue holds before the actors wait.
    :param torch_threads: torch's intra-op threads while ``learn()`` runs (restored after). ``"auto"``: one
        per op unless the machine has more than twice as many cores as threads running torch at once (then
        an equal share). On two cores one thread per op ran VMPO-LSTM 2.3x and ALD 2.1x faster than two
        (:mod:`sb3_ald.threads`).
    :param actors: who steps the envs. ``"vecenv"``: the acting copy in the main process, batched over
        a VecEnv. ``"processes"``: ``n_envs`` actor processes (forkserver, else spawn), one env and one
        acting copy each, at batch 1. ``"ray"``: the same actors as Ray actors on the cluster that
        ``ray.init()`` connected (or ``address="auto"``); needs the extra ``sb3-ald[ray]``. With a pool
        the model's own env (``get_env()``, what callbacks see) is one env in the main process that
        never steps during training, and ``on_step`` runs once per env step.
    :param max_actor_restarts: how many dead actors (env exception, killed process, lost Ray node) a pool
        replaces over one ``learn()`` before it raises.
    :param ray_actor_options: with ``actors="ray"``, Ray's options of each actor
        (``ray.remote(...).options(**ray_actor_options)``). By default (None) the actors spread evenly over
        the live nodes with a CPU; ``{"resources": {"actor_node": 0.01}}`` spreads them over the nodes
        started with that resource label; a ``scheduling_strategy`` (``"SPREAD"``, a
        ``NodeAffinitySchedulingStrategy``, a placement group's) leaves the placing to Ray. The learner
        stays in the process that calls ``learn()``.
    :param actor_runtime: what an actor process or Ray actor acts with (:mod:`sb3_ald.actor_runtimes`):
        ``"auto"`` (numpy where it can run the policy, the fastest at batch 1; else torch), ``"numpy"``,
        ``"torch"``, or a picklable factory ``(policy, seed) -> runtime``. Batched acting uses torch.
    :param actor_latency_budget_us: the paper's T_actor: if given, the actor's p99 latency of one
        acting step at batch 1 (that runtime, without the env) is measured on this machine when the
        model is set up, and a model whose actor cannot meet the budget is refused.
    :param noise_hold: env steps each draw of the acting Gaussian's noise is held for while training (Box
        actions; 1: a fresh draw each step): exploration correlated in time, as gSDE's ``sde_sample_freq``
        gives SB3's policies (:mod:`sb3_ald.noise`). ``predict`` draws afresh each step.
    :param stats_window_size: episodes the ``rollout/`` means are taken over (SB3's).
    :param tensorboard_log: folder of the TensorBoard runs (None: no TensorBoard).
    :param policy_kwargs: the policy's constructor arguments (``lstm_hidden_size``, ``d_model``, ...).
    :param verbose: 0 quiet, 1 the log table (about every 10,000 env steps), 2 debug.
    :param seed: seed of the random generators (torch, numpy, the envs, the actors).
    :param device: "cpu", "cuda" or "auto" (the learner's device; actors act on the CPU).
    """

    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = POLICY_ALIASES
    policy: RecurrentSequencePolicy
    preset_families: ClassVar[tuple[tuple[type, str | None], ...]] = (
        (AsymmetricPolicy, "asymmetric"),
        (GTrXLPolicy, "vmpo_gtrxl"),
        (LstmPolicy, "vmpo"),
    )
    # what models saved before these settings existed load with
    vtrace_lambda: float = 1.0
    dual_learning_rate: float | None = None
    estep_importance_weights: bool = False
    learner_objective: str = "vmpo"
    clip_range: float = 0.2
    n_minibatches: int = 1
    normalize_advantage: bool = False
    noise_hold: int = 1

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
        learner_objective: str = "vmpo",
        clip_range: float = 0.2,
        n_minibatches: int = 1,
        normalize_advantage: bool = False,
        async_learner: bool | str = "auto",
        queue_size: int = 4,
        torch_threads: int | str = "auto",
        actors: str = "vecenv",
        max_actor_restarts: int = 10,
        ray_actor_options: dict[str, Any] | None = None,
        actor_runtime: str | RuntimeFactory = "auto",
        actor_latency_budget_us: float | None = None,
        noise_hold: int = 1,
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
            ("n_minibatches", n_minibatches),
            ("noise_hold", noise_hold),
        ):
            check_int(name, value, 1)
        if learner_objective not in OBJECTIVES:
            raise ValueError(f"learner_objective must be one of {OBJECTIVES}, got {learner_objective!r}")
        if n_minibatches > batch_size:
            raise ValueError(
                f"n_minibatches must be at most batch_size ({batch_size}) trajectories, got {n_minibatches}"
            )
        check_positive("clip_range", clip_range)
        check_torch_threads(torch_threads)
        check_async_learner(async_learner)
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
        if ray_actor_options is not None and not isinstance(ray_actor_options, dict):
            raise ValueError(
                f"ray_actor_options must be a dict of Ray actor options or None, got {ray_actor_options!r}"
            )
        if isinstance(env, str):
            probe = gym.make(env)
            check_spaces(probe, self)
            probe.close()
        elif env is not None:
            check_spaces(env, self)
        self.n_actors = n_envs
        built: VecEnv | None = None  # the envs this constructor starts: closed if it then fails
        if actors != "vecenv":
            if vec_env_cls is not None:
                raise ValueError(f"vec_env_cls applies to actors='vecenv' only, got actors={actors!r}")
            if env is not None:
                env, self.n_actors = main_env(actors, env, n_envs, seed)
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
            self.learner_objective = learner_objective
            self.clip_range = clip_range
            self.n_minibatches = n_minibatches
            self.normalize_advantage = normalize_advantage
            self.async_learner = async_learner
            self.queue_size = queue_size
            self.torch_threads = torch_threads
            self.actors = actors
            self.max_actor_restarts = max_actor_restarts
            self.ray_actor_options = ray_actor_options
            self.actor_runtime = actor_runtime
            self.actor_latency_budget_us = actor_latency_budget_us
            self.noise_hold = noise_hold
            self._n_updates = 0  # saved with the model, so a loaded model keeps counting
            # saved with the model: whether its policy saw VecNormalize's observations, which export carries
            self.normalized_obs = bool(getattr(self.get_vec_normalize_env(), "norm_obs", False))
            if _init_setup_model:
                self._setup_model()
        except BaseException:
            if built is not None:
                close_env(built)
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
            ``policy`` picks the family for VMPO: the LSTM, GTrXL or Asymmetric baseline;
            ``learner_objective="ppo"`` the PPO entries of the CPU preset (``<family>_ppo_cpu.yml``).
        """
        register_envs(env_id)  # rl-zoo3's NoVel ids, popgym's, MiniGrid's: what the presets have entries for
        family = cls.preset_family(overrides.get("policy", "LstmPolicy"))
        if overrides.get("learner_objective", "vmpo") != "vmpo":  # PPO's own entries: <family>_ppo_cpu.yml
            if preset != "cpu":
                raise ValueError(f"learner_objective={overrides['learner_objective']!r} has CPU presets only "
                                 f"(the paper's are V-MPO's), got preset={preset!r}")  # fmt: skip
            family = f"{family}_{overrides['learner_objective']}"
        hyperparams = load_preset(family, preset, env_id)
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

    # ------------------------------------------------------------------ setup
    def _setup_model(self) -> None:
        self._setup_lr_schedule()
        self.set_random_seed(self.seed)
        self.policy = self.policy_class(  # type: ignore[assignment]
            self.observation_space, self.action_space, self.lr_schedule, **self.policy_kwargs
        ).to(self.device)
        check_runtime(self.actor_runtime, self.policy)
        check_noise_hold(self.noise_hold, self.policy.action_dist)
        if self.actor_latency_budget_us is not None:
            self.actor_latency = check_actor_latency(
                self.actor_runtime, self.policy, self.observation_space, self.actor_latency_budget_us
            )
        self._setup_learner_loop()

    @property
    def objective_modules(self) -> tuple[str, ...]:  # type: ignore[override]
        """V-MPO's duals and their optimizer, saved with the model by these names (PPO has none)."""
        return ("duals", "dual_optimizer") if self.learner_objective == "vmpo" else ()

    def _make_objective(self) -> VMPOObjective | PPOObjective:
        """The learner's objective, with this model's settings (V-MPO's duals are saved by name)."""
        common: dict[str, Any] = dict(
            gamma=self.gamma,
            n_epochs=self.n_epochs,
            use_vtrace=self.use_vtrace,
            vtrace_lambda=self.vtrace_lambda,
            vf_coef=self.vf_coef,
            ent_coef=self.ent_coef,
            max_grad_norm=self.max_grad_norm,
            on_step=self._count_update,
            after_step=self._after_learner_step,
            lock=self._params_lock,
        )
        start_state = lambda batch: self.runner.start_state(self.learner_model, batch)  # noqa: E731
        if self.learner_objective == "ppo":
            return PPOObjective(
                self.learner_model,
                start_state,
                n_minibatches=self.n_minibatches,
                clip_range=self.clip_range,
                dual_clip=DUAL_CLIP,
                normalize_advantage=self.normalize_advantage,
                rho_bar=1.0,
                **common,
            )
        objective = VMPOObjective(
            self.learner_model,
            start_state,
            learning_rate=self.lr_schedule(1),
            estep_importance_weights=self.estep_importance_weights,
            dual_learning_rate=self.dual_learning_rate,
            initial_eta=self.initial_eta,
            initial_alpha=self.initial_alpha,
            eps_eta=self.eps_eta,
            eps_alpha=self.eps_alpha,
            eps_alpha_mean=self.eps_alpha_mean,
            eps_alpha_cov=self.eps_alpha_cov,
            top_fraction=self.top_fraction,
            **common,
        )
        self.duals, self.dual_optimizer = objective.duals, objective.dual_optimizer
        return objective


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
