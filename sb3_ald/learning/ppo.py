"""The learner's second objective: PPO's clipped surrogate against the target, with V-trace (as APPO).

The actions are the actor's, so the learner's own policy never produced them: the ratio is
``r = pi_L(a|s) / pi_T(a|s)`` against the target learner that the runner evaluated over the rollout,
and V-trace corrects for the behaviour policy, with advantages ``rho_s (r_s + gamma v_{s+1} - V(s))``
and value targets ``v_s`` (``rho = min(rho_bar, pi_T / pi_A)``). Each update runs ``n_epochs`` passes
over the batch in ``n_minibatches`` groups of whole trajectories (recurrent models need their
sequences), with a value loss on PopArt's normalised targets, an entropy bonus and gradient clipping.
The actions are not the target's own samples, so where the target's density is tiny the ratio can be
huge: a negative advantage's objective is bounded below as dual-clip PPO bounds it. The distillation is
the same whatever the objective.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from typing import Any

import torch as th

from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.distributions import DiagGaussian
from sb3_ald.learning.objective import LossTerm, ObjectiveLoss, evaluate
from sb3_ald.learning.step import GuardedStep
from sb3_ald.losses import clipped_surrogate
from sb3_ald.policies import RecurrentSequencePolicy
from sb3_ald.stats import MetricMeans

_NOISE = 1e-4  # |log rho| below this is rounding, not a clipped ratio


class PPOObjective:
    """PPO with V-trace advantages on batches of trajectories, and a PopArt value head.

    :param model: the model trained (a baseline's policy, ALD's learner); its ``optimizer`` steps.
    :param start_state: the state the model starts a batch (or a minibatch of its trajectories) from.
    :param gamma: discount.
    :param n_epochs: passes over each batch.
    :param n_minibatches: groups of trajectories per pass, each one gradient step.
    :param clip_range: the surrogate's clip of the ratio to the target, ``[1 - clip, 1 + clip]``.
    :param dual_clip: bound a negative advantage's objective below by ``dual_clip * A`` (None: PPO's own).
    :param normalize_advantage: standardise each minibatch's advantages (mean 0, std 1), as SB3's PPO does;
        else they are on the scale of PopArt's normalised values.
    :param use_vtrace: correct for the behaviour policy with V-trace's importance ratios (else none).
    :param vtrace_lambda: V-trace's trace coefficient (1: n-step targets).
    :param rho_bar: V-trace's clip of the importance ratios ``pi_T / pi_A`` (and of the traces).
    :param vf_coef: the value loss's weight.
    :param ent_coef: the entropy bonus's weight.
    :param max_grad_norm: clip the gradient norm to this (None: no clipping).
    :param terms: extra loss terms on the online logits (ALD's KL to its actor).
    :param on_step: called under ``lock`` right after a step is applied.
    :param after_step: called after each applied step, outside the lock.
    :param lock: held while the parameters change (saves and snapshots take it too).
    """

    def __init__(
        self,
        model: RecurrentSequencePolicy,
        start_state: Callable[[TrajectoryBatch], Any],
        *,
        gamma: float,
        n_epochs: int,
        n_minibatches: int,
        clip_range: float,
        dual_clip: float | None,
        normalize_advantage: bool = False,
        use_vtrace: bool,
        vtrace_lambda: float,
        rho_bar: float,
        vf_coef: float,
        ent_coef: float,
        max_grad_norm: float | None,
        terms: Sequence[LossTerm] = (),
        on_step: Callable[[], None] | None = None,
        after_step: Callable[[], None] | None = None,
        lock: AbstractContextManager[Any] | None = None,
    ) -> None:
        self.model, self.start_state = model, start_state
        self.gamma, self.n_epochs, self.n_minibatches = gamma, n_epochs, n_minibatches
        self.clip_range, self.dual_clip, self.rho_bar = clip_range, dual_clip, rho_bar
        self.use_vtrace, self.vtrace_lambda = use_vtrace, vtrace_lambda
        self.normalize_advantage = normalize_advantage
        self.vf_coef, self.ent_coef = vf_coef, ent_coef
        self.terms = list(terms)
        self.guarded_step = GuardedStep(model, max_grad_norm, on_step, after_step, lock)

    @property
    def stats(self) -> MetricMeans:
        """The logged means of the steps since the last pop."""
        return self.guarded_step.stats

    @property
    def skipped(self) -> int:
        """Steps skipped for a non-finite value."""
        return self.guarded_step.skipped

    def loss(self, batch: TrajectoryBatch) -> ObjectiveLoss:
        """The clipped surrogate + value loss - entropy bonus on a batch, with V-trace advantages."""
        model, steps, dist = self.model, batch.n_steps, self.model.action_dist
        popart = model.value_net
        state = self.start_state(batch)
        out, target_logits, target_log_probs, behaviour_log_probs, returns = evaluate(
            model, batch, state, self.gamma, self.use_vtrace, self.vtrace_lambda, self.rho_bar
        )
        logits = out.logits[:steps]
        log_probs = dist.log_prob(logits, batch.actions)
        advantages = returns.advantages / popart.std  # on the scale of PopArt's normalised values
        if self.normalize_advantage and advantages.numel() > 1:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        clip = self.clip_range, self.dual_clip
        surrogate = clipped_surrogate(log_probs, target_log_probs, advantages, *clip)
        value_loss = popart.normalised_value_loss(out.values[:steps], returns.vs)
        entropy = dist.entropy(logits).mean()
        loss = surrogate.loss + self.vf_coef * value_loss - self.ent_coef * entropy
        # where V-trace clipped pi_T / pi_A: by more than float noise (the acting and target copies are often
        # the same parameters, evaluated step by step and over the sequence)
        log_rhos = target_log_probs - behaviour_log_probs
        rho_clipped = (log_rhos > math.log(self.rho_bar) + _NOISE).float().mean()
        stats = {
            "train/policy_loss": surrogate.loss.item(),
            "train/value_loss": value_loss.item(),
            "train/entropy": entropy.item(),
            "train/clip_fraction": surrogate.clip_fraction.item(),
            "train/approx_kl": surrogate.approx_kl.item(),  # to the target learner, on the actor's actions
            # the same KL in closed form: the sampled one explodes where the actor's actions sit in the
            # target's tails, which says nothing about how far the learner moved
            "train/kl_target": dist.kl(target_logits, logits.detach()).mean().item(),
            "train/rho_clipped": rho_clipped.item() if self.use_vtrace else 0.0,
            "train/advantage_std": returns.advantages.std().item(),
        }
        if isinstance(dist, DiagGaussian):  # as SB3's PPO logs it: whether the Gaussian narrows
            stats["train/std"] = logits[..., dist.d :].detach().exp().mean().item()
        for term in self.terms:
            extra, extra_stats = term(batch, logits)
            loss = loss + extra
            stats.update(extra_stats)
        return ObjectiveLoss(loss, returns.vs, stats)

    def update(self, batch: TrajectoryBatch, learning_rate: float) -> None:
        """``n_epochs`` passes over the batch in shuffled minibatches of whole trajectories; PopArt's
        statistics take the first pass's targets once, after its last step."""
        n = batch.n_trajectories
        groups = min(self.n_minibatches, n)
        for epoch in range(self.n_epochs):
            order = th.randperm(n) if groups > 1 else None
            seen: list[th.Tensor] = []
            for k in range(groups):
                minibatch = batch if order is None else batch.select(order.chunk(groups)[k])
                loss, value_targets, stats = self.loss(minibatch)
                statistics = None
                if epoch == 0:
                    seen.append(value_targets)
                    if k == groups - 1:
                        statistics = th.cat(seen, dim=1)
                checked = value_targets if statistics is None else statistics
                rates = ((self.model.optimizer, learning_rate),)
                self.guarded_step.apply(loss, stats, rates, minibatch, checked, statistics)
