"""Loss functions for the ALD learner: V-trace targets, V-MPO, PPO's clipped surrogate and distillation.

All functions work on plain torch tensors so they can be tested in isolation and reused by
both the learner (V-MPO) and the actor-learner distillation step (``categorical_kl`` gives
KL(pi_A || pi_L) and ``value_distillation_loss`` the value distillation term).
"""

import math
from collections.abc import Sequence
from typing import NamedTuple

import torch as th
import torch.nn.functional as F

from sb3_ald.distributions import ActionDistribution, Categorical

# Keeps eta strictly positive, so A / eta stays finite even when softplus underflows.
ETA_EPSILON = 1e-8


class VTraceReturns(NamedTuple):
    """V-trace outputs, both time-major ``[T, B]`` and without grad."""

    vs: th.Tensor
    advantages: th.Tensor


class VMPOLoss(NamedTuple):
    """V-MPO loss terms; ``total`` is the one to backpropagate, the rest are for logging.

    ``selected`` and ``weights`` have the flattened batch shape ``[N]``: the mask of samples in
    the top-advantage group and their psi weights (zero outside the group). ``kl`` and ``alpha``
    have shape ``[K]``, one per trust-region part, when ``alpha_param`` was ``[K]``, and are 0-d
    for a scalar ``alpha_param``.
    """

    total: th.Tensor
    policy_loss: th.Tensor
    eta_loss: th.Tensor
    alpha_loss: th.Tensor
    kl: th.Tensor
    eta: th.Tensor
    alpha: th.Tensor
    selected: th.Tensor
    weights: th.Tensor


class ClippedSurrogate(NamedTuple):
    """PPO's clipped surrogate: ``loss`` to backpropagate, and two diagnostics without grad."""

    loss: th.Tensor
    clip_fraction: th.Tensor  # share of samples whose ratio left [1 - clip, 1 + clip]
    approx_kl: th.Tensor  # KL(old || new) estimated from the ratios: mean((r - 1) - log r)


MAX_LOG_RATIO = 20.0  # PPO's log ratio to the target is capped here before exp (clipped_surrogate)
MAX_SKIPPED_IN_A_ROW = 5  # updates in a row with a non-finite value before training stops with an error


class NonFiniteError(FloatingPointError):
    """Updates kept producing NaN or inf: training stops rather than corrupt the parameters."""


def all_finite(tensors: list[th.Tensor | None]) -> bool:
    """Whether every value of every tensor is finite (None entries, unused parameters, are skipped).

    One norm over them all answers when it is finite (a NaN or an infinity makes it not): a few kernels
    instead of three ops per tensor, which for a learner's 30 gradients cost as much as its Adam step.
    Only a norm that is not finite, which huge finite values can also give, looks at each tensor.
    """
    present = [t for t in tensors if t is not None]
    if not present or math.isfinite(th.nn.utils.get_total_norm(present).item()):
        return True
    return bool(th.stack([th.isfinite(t).all() for t in present]).all())


def inverse_softplus(x: float) -> float:
    """Return ``y`` with ``softplus(y) == x``, to initialise the dual parameters (e.g. eta = 1)."""
    if x <= 0:
        raise ValueError(f"inverse_softplus needs x > 0, got x={x}")
    # log(exp(x) - 1) written so that it does not overflow for large x
    return x + math.log(-math.expm1(-x))


def categorical_kl(p_logits: th.Tensor, q_logits: th.Tensor) -> th.Tensor:
    """Per-sample KL(p || q) between categoricals given by logits over the last dim.

    Uses log_softmax, so large logits stay finite. ALD uses it for KL(pi_A || pi_L); callers
    detach whichever side must not receive gradient. Same as ``Categorical(A).kl``.
    """
    return Categorical(p_logits.shape[-1]).kl(p_logits, q_logits)


def _masked_mean(x: th.Tensor, mask: th.Tensor | None) -> th.Tensor:
    if mask is None:
        return x.mean()
    if mask.shape != x.shape:
        raise ValueError(f"mask shape {tuple(mask.shape)} does not match {tuple(x.shape)}")
    if not mask.any():
        raise ValueError("mask selects no samples")
    return x[mask.bool()].mean()


def value_distillation_loss(
    student_values: th.Tensor, teacher_values: th.Tensor, mask: th.Tensor | None = None
) -> th.Tensor:
    """Mean of ``0.5 * (teacher - student)^2`` over valid samples; the teacher gets no gradient."""
    if student_values.shape != teacher_values.shape:
        raise ValueError(
            f"student_values shape {tuple(student_values.shape)} != "
            f"teacher_values shape {tuple(teacher_values.shape)}"
        )
    return _masked_mean(0.5 * (teacher_values.detach() - student_values) ** 2, mask)


@th.no_grad()
def vtrace(
    behaviour_log_probs: th.Tensor,
    target_log_probs: th.Tensor,
    rewards: th.Tensor,
    values: th.Tensor,
    bootstrap_value: th.Tensor,
    terminations: th.Tensor,
    truncations: th.Tensor,
    gamma: float,
    truncation_values: th.Tensor | None = None,
    rho_bar: float = 1.0,
    c_bar: float = 1.0,
    lambda_: float = 1.0,
) -> VTraceReturns:
    """V-trace value targets and policy-gradient advantages (Espeholt et al. 2018).

    All tensors are time-major ``[T, B]`` except ``bootstrap_value`` ``[B]`` = V(x_T).
    ``terminations[t]``/``truncations[t]`` mark that the episode ended after step t. The
    recursion never crosses an episode end: after a termination the next value is 0, after a
    truncation (time limit) it is ``truncation_values[t]``, the value of the true final
    observation, which is required whenever any truncation is set (ignored elsewhere). A step
    that is both terminated and truncated counts as terminated.

    Advantages are ``rho_t * (r_t + gamma * vs_{t+1} - V(x_t))`` with the same episode-end rule (with
    ``lambda_ < 1``, ``lambda_ * vs_{t+1} + (1 - lambda_) * V(x_{t+1})`` in place of ``vs_{t+1}``).
    Importance ratios are clipped in log space: ``rho_t = min(rho_bar, pi/mu)``, ``c_t = min(c_bar, pi/mu)``.
    ``lambda_`` scales the traces, ``c_t = lambda_ * min(c_bar, pi/mu)`` (as rlax's ``vtrace``): 1 gives
    the paper's n-step targets, less mixes in shorter ones (on-policy, TD(lambda) returns), trading bias
    from the value function for less variance.
    """
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got gamma={gamma}")
    if rho_bar <= 0:
        raise ValueError(f"rho_bar must be > 0, got rho_bar={rho_bar}")
    if c_bar <= 0:
        raise ValueError(f"c_bar must be > 0, got c_bar={c_bar}")
    if not 0.0 <= lambda_ <= 1.0:
        raise ValueError(f"lambda_ must be in [0, 1], got lambda_={lambda_}")
    if values.dim() != 2:
        raise ValueError(f"values must be time-major [T, B], got shape {tuple(values.shape)}")
    for name, tensor in (
        ("behaviour_log_probs", behaviour_log_probs),
        ("target_log_probs", target_log_probs),
        ("rewards", rewards),
        ("terminations", terminations),
        ("truncations", truncations),
    ):
        if tensor.shape != values.shape:
            raise ValueError(f"{name} shape {tuple(tensor.shape)} != values shape {tuple(values.shape)}")
    if bootstrap_value.shape != values.shape[1:]:
        raise ValueError(f"bootstrap_value must have shape [B]={tuple(values.shape[1:])}")

    terminations = terminations.bool()
    truncations = truncations.bool() & ~terminations
    next_values = th.cat([values[1:], bootstrap_value.unsqueeze(0)], dim=0)
    # Value of the state following each step, as used by the one-step target.
    next_values = th.where(terminations, th.zeros_like(next_values), next_values)
    if truncation_values is not None:  # no branch on the data: the loss compiles as one graph
        if truncation_values.shape != values.shape:
            raise ValueError(f"truncation_values shape {tuple(truncation_values.shape)} != values shape")
        next_values = th.where(truncations, truncation_values, next_values)
    elif truncations.any():
        raise ValueError("truncation_values is required when any truncation is True")
    not_done = ~(terminations | truncations)

    log_rhos = target_log_probs - behaviour_log_probs
    rhos = th.exp(th.clamp(log_rhos, max=math.log(rho_bar)))
    cs = lambda_ * th.exp(th.clamp(log_rhos, max=math.log(c_bar)))
    deltas = rhos * (rewards + gamma * next_values - values)
    # Continuation factor of the recursion, zero across episode ends.
    continuation = gamma * cs * not_done

    vs_minus_values = th.zeros_like(values)
    acc = th.zeros_like(bootstrap_value)
    for t in reversed(range(values.shape[0])):
        acc = deltas[t] + continuation[t] * acc
        vs_minus_values[t] = acc
    vs = values + vs_minus_values

    # the policy's advantage bootstraps on lambda * vs_{t+1} + (1 - lambda) * V(x_{t+1}), as rlax's
    # vtrace_td_error_and_advantage: GAE(lambda) on-policy, the n-step advantage at lambda 1
    next_vs = th.cat([lambda_ * vs[1:] + (1.0 - lambda_) * values[1:], bootstrap_value.unsqueeze(0)], dim=0)
    next_vs = th.where(not_done, next_vs, next_values)
    advantages = rhos * (rewards + gamma * next_vs - values)
    return VTraceReturns(vs=vs, advantages=advantages)


def vmpo_loss(
    dist: ActionDistribution,
    logits: th.Tensor,
    target_logits: th.Tensor,
    actions: th.Tensor,
    advantages: th.Tensor,
    eta_param: th.Tensor,
    alpha_param: th.Tensor,
    eps_eta: float = 0.1,
    eps_alpha: float | Sequence[float] = 0.004,
    top_fraction: float = 0.5,
    mask: th.Tensor | None = None,
    log_weights: th.Tensor | None = None,
) -> VMPOLoss:
    """V-MPO loss (Song et al. 2019) for any ``ActionDistribution``.

    ``logits``/``target_logits`` are the flat parameters ``[..., P]``; ``actions`` are
    ``[..., *dist.action_shape]``; ``advantages`` and ``mask`` have the leading shape, and all are
    flattened to ``[N]`` samples. The top ``floor(top_fraction * n)`` (at least one) valid samples
    by advantage get weights ``psi = softmax(A / eta)`` (eta detached) for the weighted
    maximum-likelihood policy loss, of ``dist.m_step_log_prob`` (a Gaussian's is MPO's decoupled one: the
    mean under the target's std, the std about the target's mean). The temperature loss
    ``eta * eps_eta + eta * log(mean(exp(A / eta)))`` trains eta only and is evaluated around
    max(A) so tiny eta and huge advantages stay finite. The trust region has one part per
    ``dist.trust_region_names`` (K of them: KL(pi_target || pi) for discrete policies, the decoupled
    mean and covariance KLs for a Gaussian), each with the Lagrangian
    ``alpha_k.detach() * KL_k + alpha_k * (eps_k - KL_k.detach())``, summed over k.
    ``eta = softplus(eta_param) + ETA_EPSILON`` and ``alpha = softplus(alpha_param)``;
    ``alpha_param`` is ``[K]``, or a scalar when K = 1, and ``eps_alpha`` is one float for every
    part or K floats. Use ``inverse_softplus`` to pick initial parameters.

    ``log_weights`` (leading shape, detached) are log importance weights of the samples' actions, for
    samples drawn by another policy than the one the trust region holds to: they enter the E-step as
    ``psi = softmax(A / eta + log_w)`` and the temperature loss as ``log(mean(w * exp(A / eta)))``, so the
    non-parametric target is ``pi_target * exp(A / eta)`` rather than the behaviour's (MPO's off-policy
    form). The top-k selection stays by advantage.
    """
    n_parts = len(dist.trust_region_names)
    eps_alphas = list(eps_alpha) if isinstance(eps_alpha, Sequence) else [float(eps_alpha)] * n_parts
    if eps_eta <= 0:
        raise ValueError(f"eps_eta must be > 0, got eps_eta={eps_eta}")
    if len(eps_alphas) != n_parts or any(eps <= 0 for eps in eps_alphas):
        raise ValueError(
            f"eps_alpha must be > 0, one float or {n_parts} for the trust-region parts "
            f"{dist.trust_region_names}, got eps_alpha={eps_alpha}"
        )
    if alpha_param.shape != (n_parts,) and not (n_parts == 1 and alpha_param.dim() == 0):
        raise ValueError(
            f"alpha_param must have shape [{n_parts}] for the trust-region parts {dist.trust_region_names}"
            f"{' (or be a scalar)' if n_parts == 1 else ''}, got {tuple(alpha_param.shape)}"
        )
    if not 0.0 < top_fraction <= 1.0:
        raise ValueError(f"top_fraction must be in (0, 1], got top_fraction={top_fraction}")
    if logits.shape[-1:] != (dist.n_params,):
        raise ValueError(
            f"logits must have shape [..., {dist.n_params}] for {dist}, got {tuple(logits.shape)}"
        )
    if target_logits.shape != logits.shape:
        raise ValueError(f"target_logits shape {tuple(target_logits.shape)} != logits shape")
    batch_shape = logits.shape[:-1]
    if actions.shape != batch_shape + dist.action_shape:
        raise ValueError(
            f"actions shape {tuple(actions.shape)} != logits batch shape + action shape "
            f"{tuple(batch_shape + dist.action_shape)}"
        )
    if advantages.shape != batch_shape:
        raise ValueError(
            f"advantages shape {tuple(advantages.shape)} != logits batch shape {tuple(batch_shape)}"
        )
    if mask is not None and mask.shape != batch_shape:
        raise ValueError(f"mask shape {tuple(mask.shape)} != logits batch shape {tuple(batch_shape)}")
    if log_weights is not None and log_weights.shape != batch_shape:
        raise ValueError(
            f"log_weights shape {tuple(log_weights.shape)} != logits batch shape {tuple(batch_shape)}"
        )

    logits = logits.reshape(-1, dist.n_params)
    target_logits = target_logits.reshape(-1, dist.n_params).detach()
    actions = actions.reshape(-1, *dist.action_shape)
    advantages = advantages.reshape(-1).detach()
    valid = th.ones_like(advantages, dtype=th.bool) if mask is None else mask.reshape(-1).bool()
    n_valid = advantages.numel() if mask is None else int(valid.sum())  # no sync without a mask
    if n_valid == 0:
        raise ValueError("mask selects no samples")

    eta = F.softplus(eta_param) + ETA_EPSILON
    alpha = F.softplus(alpha_param)

    # Top-k over valid samples only: invalid ones are pushed below every valid advantage.
    # The small tolerance keeps e.g. 0.3 * 10 from flooring to 2.
    n_top = max(1, math.floor(top_fraction * n_valid + 1e-6))
    ranked = th.where(valid, advantages, th.full_like(advantages, -math.inf))
    top_idx = th.topk(ranked, n_top, sorted=False).indices
    top_adv = advantages[top_idx]
    # eta * log(mean(exp(A / eta))) == max(A) + eta * (logsumexp((A - max(A)) / eta) - log(n)):
    # the centred form keeps both the value and its gradient into eta well conditioned.
    max_adv = top_adv.max()
    scaled, centred = top_adv / eta.detach(), (top_adv - max_adv) / eta
    if log_weights is not None:  # the off-policy E-step tilts both by log w; plain V-MPO adds nothing
        top_log_w = log_weights.reshape(-1)[top_idx].detach()
        scaled, centred = scaled + top_log_w, centred + top_log_w

    log_probs = dist.m_step_log_prob(logits[top_idx], target_logits[top_idx], actions[top_idx])
    psi = th.softmax(scaled, dim=0)
    policy_loss = -(psi * log_probs).sum()

    eta_loss = eta * eps_eta + max_adv + eta * (th.logsumexp(centred, dim=0) - math.log(n_top))

    if mask is not None:  # masked rows may hold anything: keep them out of the graph
        target_logits, logits = target_logits[valid], logits[valid]
    kl = dist.trust_region_kls(target_logits, logits).mean(dim=0)  # [K]
    eps = kl.new_tensor(eps_alphas)
    if alpha_param.dim() == 0:
        kl, eps = kl[0], eps[0]
    alpha_loss = (alpha.detach() * kl + alpha * (eps - kl.detach())).sum()

    selected = th.zeros_like(valid)
    selected[top_idx] = True
    weights = th.zeros_like(advantages)
    weights[top_idx] = psi.detach()
    return VMPOLoss(
        total=policy_loss + eta_loss + alpha_loss,
        policy_loss=policy_loss,
        eta_loss=eta_loss,
        alpha_loss=alpha_loss,
        kl=kl,
        eta=eta.detach(),
        alpha=alpha.detach(),
        selected=selected,
        weights=weights,
    )


def clipped_surrogate(
    log_probs: th.Tensor,
    old_log_probs: th.Tensor,
    advantages: th.Tensor,
    clip_range: float,
    dual_clip: float | None = None,
) -> ClippedSurrogate:
    """PPO's clipped surrogate (Schulman et al., 2017), to minimise: ``-mean(min(r A, clip(r) A))``.

    ``r = exp(log_probs - old_log_probs)`` is the ratio of the policy trained to the one the advantages
    were taken against (ALD: the target learner); gradients flow through ``log_probs`` only. With
    ``dual_clip`` c > 1, the objective of a negative advantage is also bounded below by ``c A`` (dual-clip
    PPO, Ye et al., 2020): actions the behaviour policy took where the target's density is tiny (a
    Gaussian's tails) give huge ratios, and their unbounded ``r A`` would otherwise swamp the gradient.
    """
    if clip_range <= 0:
        raise ValueError(f"clip_range must be > 0, got clip_range={clip_range}")
    if dual_clip is not None and dual_clip <= 1:
        raise ValueError(f"dual_clip must be > 1 or None, got dual_clip={dual_clip}")
    # Capped before exp: an action deep in the target's tail overflows the ratio to inf, and inf * 0 (a zero
    # advantage, or the branch min/max did not pick) is NaN in the loss or its gradient. Past the cap
    # (r = e^20) the clipped objective is flat in r anyway (clip(r) A, or the dual clip's c A), so only PPO's
    # own unbounded r A of a negative advantage without a dual clip loses a gradient, of over 4e8 A.
    log_ratio = (log_probs - old_log_probs.detach()).clamp(max=MAX_LOG_RATIO)
    ratio = th.exp(log_ratio)
    advantages = advantages.detach()
    surrogate = th.min(ratio * advantages, th.clamp(ratio, 1.0 - clip_range, 1.0 + clip_range) * advantages)
    if dual_clip is not None:
        surrogate = th.where(advantages < 0, th.max(surrogate, dual_clip * advantages), surrogate)
    with th.no_grad():
        clip_fraction = ((ratio - 1.0).abs() > clip_range).float().mean()
        approx_kl = ((ratio - 1.0) - log_ratio).mean()
    return ClippedSurrogate(-surrogate.mean(), clip_fraction, approx_kl)
