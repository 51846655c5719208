"""The learner's objective: V-MPO with V-trace and PopArt, its loss over a batch and its update.

:class:`VMPOObjective` owns what the loss needs beyond the model (V-MPO's duals and their optimizer) and
what one update does: ``n_epochs`` Adam steps of the model and the duals, PopArt's statistics from the
batch's targets, and the guard that skips a step with a non-finite value. What an algorithm adds is handed
in, not overridden: extra loss terms on the online logits (ALD's KL to its actor), and what to do when a
step has been applied (count it, refresh the target). PPO's objective (:mod:`sb3_ald.learning.ppo`)
plugs in beside it with the same :class:`Objective` interface.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from typing import Any, NamedTuple, Protocol

import torch as th
from torch import nn

from sb3_ald.buffers import TrajectoryBatch
from sb3_ald.distributions import DiagGaussian
from sb3_ald.learning.step import GuardedStep
from sb3_ald.losses import VTraceReturns, inverse_softplus, vmpo_loss, vtrace
from sb3_ald.policies import RecurrentSequencePolicy, SequenceOutput
from sb3_ald.stats import MetricMeans

#: an extra loss term on the batch and the online model's logits [T, B, P]: (loss, what to log)
LossTerm = Callable[[TrajectoryBatch, th.Tensor], tuple[th.Tensor, dict[str, float]]]


class VMPODuals(nn.Module):
    """V-MPO's Lagrange multipliers, softplus-parameterised: temperature eta and KL multiplier alpha.

    alpha is one scalar, or one per part of a decoupled trust region (a Gaussian's mean and covariance).
    """

    def __init__(self, initial_eta: float, initial_alpha: float, n_alpha: int = 1) -> None:
        super().__init__()
        self.eta = nn.Parameter(th.tensor(inverse_softplus(initial_eta)))
        alpha = th.tensor(inverse_softplus(initial_alpha))
        self.alpha = nn.Parameter(alpha if n_alpha == 1 else alpha.repeat(n_alpha))


class ObjectiveLoss(NamedTuple):
    loss: th.Tensor
    value_targets: th.Tensor  # V-trace's v_s [T, B], which PopArt's statistics take
    stats: dict[str, float]


class Evaluated(NamedTuple):
    """The online model over a batch and V-trace's returns from its values: where every objective starts."""

    out: SequenceOutput
    target_logits: th.Tensor  # pi_T: the runner's target, else the behaviour policy's
    target_log_probs: th.Tensor
    behaviour_log_probs: th.Tensor
    returns: VTraceReturns


def evaluate(
    model: RecurrentSequencePolicy,
    batch: TrajectoryBatch,
    state: Any,
    gamma: float,
    use_vtrace: bool,
    vtrace_lambda: float,
    rho_bar: float = 1.0,
) -> Evaluated:
    """The model from ``state`` over the batch, and V-trace's targets and advantages on its (unnormalised,
    detached) values, with ``rho = min(rho_bar, pi_T / pi_A)`` (none without ``use_vtrace``)."""
    steps, dist = batch.n_steps, model.action_dist
    out = model.forward_sequence(batch.observations, batch.episode_starts, state)
    target_logits = batch.behaviour_logits if batch.target_logits is None else batch.target_logits
    behaviour_log_probs = dist.log_prob(batch.behaviour_logits, batch.actions)
    target_log_probs = dist.log_prob(target_logits, batch.actions)
    values = model.value_net.unnormalise(out.values.detach())
    returns = vtrace(
        behaviour_log_probs,
        target_log_probs if use_vtrace else behaviour_log_probs,
        batch.rewards,
        values[:steps],
        values[steps],
        batch.terminations,
        batch.truncations,
        gamma,
        truncation_values=batch.truncation_values,
        rho_bar=rho_bar,
        c_bar=rho_bar,
        lambda_=vtrace_lambda,
    )
    return Evaluated(out, target_logits, target_log_probs, behaviour_log_probs, returns)


class Objective(Protocol):
    """What the shell trains with: V-MPO's (:class:`VMPOObjective`) or PPO's
    (:class:`~sb3_ald.learning.ppo.PPOObjective`)."""

    terms: list[LossTerm]  # extra loss terms on the online logits, handed in (ALD's KL to its actor)

    @property
    def stats(self) -> MetricMeans:
        """The logged means of the steps since the last pop."""
        ...

    @property
    def skipped(self) -> int:
        """Steps skipped for a non-finite value."""
        ...

    def loss(self, batch: TrajectoryBatch) -> ObjectiveLoss:
        """The loss on one batch (or minibatch), with its value targets and what to log."""
        ...

    def update(self, batch: TrajectoryBatch, learning_rate: float) -> None:
        """Every gradient step the objective takes on a batch."""
        ...


class VMPOObjective:
    """V-MPO (Song et al., 2019) on batches of trajectories, with V-trace returns and a PopArt value head.

    :param model: the model trained (VMPO's policy, ALD's learner); its ``optimizer`` takes its steps.
    :param start_state: the state the model starts a batch from.
    :param terms: extra loss terms on the online logits.
    :param on_step: called under ``lock`` right after a step is applied.
    :param after_step: called after each applied step, outside the lock.
    :param lock: held while the parameters change (saves and snapshots take it too).
    :param learning_rate: the duals' optimizer's rate until the first step sets it.

    The other parameters are VMPO's, documented there.
    """

    def __init__(
        self,
        model: RecurrentSequencePolicy,
        start_state: Callable[[TrajectoryBatch], Any],
        *,
        learning_rate: float,
        gamma: float,
        n_epochs: int,
        use_vtrace: bool,
        vtrace_lambda: float,
        estep_importance_weights: bool,
        dual_learning_rate: float | None,
        initial_eta: float,
        initial_alpha: float,
        eps_eta: float,
        eps_alpha: float,
        eps_alpha_mean: float,
        eps_alpha_cov: float,
        top_fraction: float,
        vf_coef: float,
        ent_coef: float,
        max_grad_norm: float | None,
        terms: Sequence[LossTerm] = (),
        on_step: Callable[[], None] | None = None,
        after_step: Callable[[], None] | None = None,
        lock: AbstractContextManager[Any] | None = None,
    ) -> None:
        self.model, self.start_state = model, start_state
        self.gamma, self.n_epochs = gamma, n_epochs
        self.use_vtrace, self.vtrace_lambda = use_vtrace, vtrace_lambda
        self.estep_importance_weights = estep_importance_weights
        self.dual_learning_rate = dual_learning_rate
        self.eps_eta, self.top_fraction = eps_eta, top_fraction
        self.eps_alpha, self.eps_alpha_mean, self.eps_alpha_cov = eps_alpha, eps_alpha_mean, eps_alpha_cov
        self.vf_coef, self.ent_coef, self.max_grad_norm = vf_coef, ent_coef, max_grad_norm
        self.terms = list(terms)
        self.guarded_step = GuardedStep(model, max_grad_norm, on_step, after_step, lock)
        parts = len(model.action_dist.trust_region_names)
        self.duals = VMPODuals(initial_eta, initial_alpha, parts).to(model.device)
        self.dual_optimizer = th.optim.Adam(self.duals.parameters(), lr=self.dual_lr(learning_rate))

    @property
    def stats(self) -> MetricMeans:
        """The logged means of the steps since the last pop."""
        return self.guarded_step.stats

    @property
    def skipped(self) -> int:
        """Steps skipped for a non-finite value."""
        return self.guarded_step.skipped

    @property
    def trust_region_eps(self) -> float | tuple[float, ...]:
        """One KL bound per part of the trust region: the Gaussian's mean and covariance, or the whole KL."""
        if self.model.action_dist.trust_region_names == ("mean", "cov"):
            return self.eps_alpha_mean, self.eps_alpha_cov
        return self.eps_alpha

    def dual_lr(self, model_lr: float) -> float:
        """The duals' learning rate: their own, else the model's."""
        return model_lr if self.dual_learning_rate is None else self.dual_learning_rate

    def loss(self, batch: TrajectoryBatch) -> ObjectiveLoss:
        """V-MPO + value loss on one batch, with V-trace targets and PopArt-normalised advantages."""
        model, steps = self.model, batch.n_steps
        popart, dist = model.value_net, model.action_dist
        out, target_logits, target_log_probs, behaviour_log_probs, returns = evaluate(
            model, batch, self.start_state(batch), self.gamma, self.use_vtrace, self.vtrace_lambda
        )
        vmpo = vmpo_loss(
            dist,
            out.logits[:steps],
            target_logits,
            batch.actions,
            returns.advantages / popart.std,
            self.duals.eta,
            self.duals.alpha,
            eps_eta=self.eps_eta,
            eps_alpha=self.trust_region_eps,
            top_fraction=self.top_fraction,
            log_weights=self._estep_log_weights(target_log_probs, behaviour_log_probs),
        )
        value_loss = popart.normalised_value_loss(out.values[:steps], returns.vs)
        stats = {
            "train/policy_loss": vmpo.policy_loss.item(),
            "train/eta_loss": vmpo.eta_loss.item(),
            "train/alpha_loss": vmpo.alpha_loss.item(),
            "train/eta": vmpo.eta.item(),
            "train/value_loss": value_loss.item(),
            "train/advantage_std": returns.advantages.std().item(),
            # how many of the top half really pull: 1 / sum(psi^2) over the selected, as a fraction
            "train/top_ess": 1.0 / (vmpo.weights**2).sum().item() / max(int(vmpo.selected.sum()), 1),
        }
        if isinstance(dist, DiagGaussian):  # as SB3's PPO logs it: whether the Gaussian narrows
            stats["train/std"] = out.logits[..., dist.d :].detach().exp().mean().item()
        names = dist.trust_region_names
        suffixes = [""] if len(names) == 1 else [f"_{name}" for name in names]
        for suffix, kl, alpha in zip(suffixes, vmpo.kl.reshape(-1), vmpo.alpha.reshape(-1), strict=True):
            stats[f"train/kl{suffix}"], stats[f"train/alpha{suffix}"] = kl.item(), alpha.item()
        loss = vmpo.total + self.vf_coef * value_loss
        if self.ent_coef > 0:
            entropy = dist.entropy(out.logits[:steps]).mean()
            loss = loss - self.ent_coef * entropy
            stats["train/entropy"] = entropy.item()
        for term in self.terms:
            extra, extra_stats = term(batch, out.logits[:steps])
            loss = loss + extra
            stats.update(extra_stats)
        return ObjectiveLoss(loss, returns.vs, stats)

    def _estep_log_weights(
        self, target_log_probs: th.Tensor, behaviour_log_probs: th.Tensor
    ) -> th.Tensor | None:
        """log min(1, pi_target / pi_behaviour) per sample when the E-step is importance-weighted."""
        if not self.estep_importance_weights:
            return None
        return th.clamp(target_log_probs - behaviour_log_probs, max=0.0)

    def update(self, batch: TrajectoryBatch, learning_rate: float) -> None:
        """``n_epochs`` gradient steps on the batch; PopArt's statistics take its targets once."""
        for epoch in range(self.n_epochs):
            self.step(batch, learning_rate, update_statistics=epoch == 0)

    def step(self, batch: TrajectoryBatch, learning_rate: float, update_statistics: bool = True) -> bool:
        """One Adam step of the model and the duals, and PopArt's statistics; False if it was skipped."""
        loss, value_targets, stats = self.loss(batch)
        rates = ((self.model.optimizer, learning_rate), (self.dual_optimizer, self.dual_lr(learning_rate)))
        statistics = value_targets if update_statistics else None
        return self.guarded_step.apply(loss, stats, rates, batch, value_targets, statistics)
