"""An independent plain-torch port of RLlib's APPO loss and its torch V-trace, for tests only.

What was read (ray-project/ray on GitHub, the stored versions at these commits):

- ``rllib/algorithms/appo/torch/appo_torch_learner.py`` at 201adae2b2c5a65acfc229d824f422e5b1921f62
  (new API stack, ``APPOTorchLearner.compute_loss_for_module``) and at
  04bef2a474ec9996fd16922ccd74c82fdbe2fefa (an earlier learner of the same shape);
- ``rllib/algorithms/appo/appo_torch_policy.py`` at 0d59439fe30b057091102a9f1fe653cb1920983a
  (old stack, ``APPOTorchPolicy.loss``, same maths);
- ``rllib/algorithms/impala/torch/vtrace_torch_v2.py`` at 1455abb8eb5e2f8c61a99d429cfd68715e0ad603
  (``vtrace_torch``) and ``rllib/algorithms/impala/vtrace_torch.py`` at
  4fbdecaa04bf593a24921890b918f1f95ed03292 (``from_importance_weights`` / ``multi_from_logits``),
  which compute the same V-trace.

Nothing here is copied; it is rewritten from the maths those files implement. RLlib's APPO, as read:

- three policies: the behaviour policy mu (the actor's log-probs, stored in the batch), the *old* policy
  (the target network's logits, no gradient), and the *current* policy being trained;
- V-trace runs with the old policy as its target: ``log_rho = log pi_old(a) - log mu(a)``,
  ``rho = min(clip_rho_threshold, e^log_rho)`` for the vs deltas, ``c = min(1, e^log_rho)`` (c-bar is fixed
  at 1 in RLlib), ``pg_rho = min(clip_pg_rho_threshold, e^log_rho)`` for the advantages;
  ``discount_t = gamma * (1 - terminated_t)``; ``vs_t - V_t = delta_t + discount_t c_t (vs_{t+1} - V_{t+1})``
  with ``delta_t = rho_t (r_t + discount_t V_{t+1} - V_t)``; ``pg_adv_t = pg_rho_t (r_t + discount_t vs_{t+1}
  - V_t)`` with ``vs_T = V_T = bootstrap``; vs and the advantages are detached;
- the surrogate's ratio is ``is_ratio * pi_cur(a) / mu(a)`` with ``is_ratio = clip(mu(a) / pi_old(a), 0, 2)``:
  i.e. ``pi_cur / pi_old`` unless ``mu / pi_old > 2``, where it becomes ``2 pi_cur / mu`` (smaller);
  ``policy_loss = -mean(min(A r, A clip(r, 1 - eps, 1 + eps)))``;
- ``vf_loss = 0.5 mean((V - vs)^2)`` (gradient through V only), ``entropy = mean(H(pi_cur))``, and
  ``total = policy_loss + vf_loss_coeff vf_loss - entropy_coeff entropy (+ kl_coeff KL(pi_old || pi_cur))``.

Two additions that RLlib does not have, both default to RLlib's behaviour: ``c_bar`` (the paper's c-bar;
RLlib hard-codes 1) and ``is_ratio_max`` (RLlib hard-codes 2; ``None`` drops the is_ratio clip, so the ratio
is exactly pi_cur / pi_old). RLlib's optional loss mask and KL term are left out (all-ones mask, no KL).
"""

from typing import NamedTuple

import torch as th
from torch.distributions import Categorical as TorchCategorical


class RefVTrace(NamedTuple):
    vs: th.Tensor  # [T, B], detached
    pg_advantages: th.Tensor  # [T, B], detached


class RefAPPOLoss(NamedTuple):
    total: th.Tensor
    policy_loss: th.Tensor
    vf_loss: th.Tensor
    entropy: th.Tensor
    ratio: th.Tensor  # [T, B], the ratio the surrogate clips
    vs: th.Tensor
    pg_advantages: th.Tensor


def _capped(x: th.Tensor, cap: float | None) -> th.Tensor:
    return x if cap is None else th.clamp(x, max=cap)


def ref_vtrace(
    log_rhos: th.Tensor,
    discounts: th.Tensor,
    rewards: th.Tensor,
    values: th.Tensor,
    bootstrap_value: th.Tensor,
    clip_rho_threshold: float | None = 1.0,
    clip_pg_rho_threshold: float | None = 1.0,
    c_bar: float = 1.0,
) -> RefVTrace:
    """V-trace from log importance weights, time-major ``[T, B]``, ``bootstrap_value`` ``[B]``.

    ``discounts`` is gamma where the step did not end the episode and 0 where it did (RLlib's convention).
    ``c_bar`` is not an RLlib option (RLlib uses 1); it caps the trace coefficients ``c_t``.
    """
    weights = th.exp(log_rhos)
    rho = _capped(weights, clip_rho_threshold)
    trace = th.clamp(weights, max=c_bar)
    pg_rho = _capped(weights, clip_pg_rho_threshold)

    # V(x_{t+1}) for every t, the bootstrap standing in after the last step
    successor_values = th.cat([values[1:], bootstrap_value[None]], dim=0)
    td = rho * (rewards + discounts * successor_values - values)

    # backward pass: correction_t = td_t + discount_t * c_t * correction_{t+1}, correction_T = 0
    horizon = values.shape[0]
    corrections: list[th.Tensor] = [th.zeros_like(bootstrap_value)] * (horizon + 1)
    for t in range(horizon - 1, -1, -1):
        corrections[t] = td[t] + discounts[t] * trace[t] * corrections[t + 1]
    vs = values + th.stack(corrections[:horizon], dim=0)

    successor_vs = th.cat([vs[1:], bootstrap_value[None]], dim=0)
    pg_advantages = pg_rho * (rewards + discounts * successor_vs - values)
    return RefVTrace(vs=vs.detach(), pg_advantages=pg_advantages.detach())


def ref_appo_loss(
    logits: th.Tensor,
    old_logits: th.Tensor,
    behaviour_log_probs: th.Tensor,
    actions: th.Tensor,
    rewards: th.Tensor,
    values: th.Tensor,
    bootstrap_value: th.Tensor,
    terminations: th.Tensor,
    gamma: float,
    clip_param: float,
    vf_loss_coeff: float = 0.5,
    entropy_coeff: float = 0.01,
    clip_rho_threshold: float | None = 1.0,
    clip_pg_rho_threshold: float | None = 1.0,
    c_bar: float = 1.0,
    is_ratio_max: float | None = 2.0,
) -> RefAPPOLoss:
    """RLlib's APPO loss for a categorical policy.

    ``logits`` / ``old_logits`` are the current and target-network logits ``[T, B, A]``,
    ``behaviour_log_probs`` log mu(a) ``[T, B]``, ``actions`` ``[T, B]`` (long), ``terminations`` ``[T, B]``
    (the episode ended after step t), ``bootstrap_value`` ``[B]`` = V(x_T).
    """
    current = TorchCategorical(logits=logits)
    old = TorchCategorical(logits=old_logits.detach())
    current_logp = current.log_prob(actions)
    old_logp = old.log_prob(actions)
    behaviour_logp = behaviour_log_probs.detach()

    discounts = gamma * (1.0 - terminations.to(values.dtype))
    returns = ref_vtrace(
        log_rhos=old_logp - behaviour_logp,
        discounts=discounts,
        rewards=rewards,
        values=values,
        bootstrap_value=bootstrap_value,
        clip_rho_threshold=clip_rho_threshold,
        clip_pg_rho_threshold=clip_pg_rho_threshold,
        c_bar=c_bar,
    )

    # RLlib's ratio: (mu / pi_old, clipped to [0, is_ratio_max]) * (pi_cur / mu)
    behaviour_over_old = th.exp(behaviour_logp - old_logp)
    if is_ratio_max is not None:
        behaviour_over_old = th.clamp(behaviour_over_old, 0.0, is_ratio_max)
    ratio = behaviour_over_old * th.exp(current_logp - behaviour_logp)

    adv = returns.pg_advantages
    unclipped = adv * ratio
    clipped = adv * th.clamp(ratio, 1.0 - clip_param, 1.0 + clip_param)
    policy_loss = -th.minimum(unclipped, clipped).mean()

    vf_loss = 0.5 * ((values - returns.vs) ** 2).mean()
    entropy = current.entropy().mean()
    total = policy_loss + vf_loss_coeff * vf_loss - entropy_coeff * entropy
    return RefAPPOLoss(
        total=total,
        policy_loss=policy_loss,
        vf_loss=vf_loss,
        entropy=entropy,
        ratio=ratio,
        vs=returns.vs,
        pg_advantages=returns.pg_advantages,
    )
