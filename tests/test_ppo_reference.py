"""Our V-trace + PPO clipped surrogate checked against an independent port of RLlib's APPO loss.

The port is ``tests/reference_appo.py`` (its docstring names the RLlib files and commits read). Our side is
the composition an APPO-style learner would use: ``vtrace(mu, pi_old, ...)`` for the value targets and the
advantages, ``clipped_surrogate(log pi_cur, log pi_old, advantages, clip)``, ``0.5 mean((vs - V)^2)`` and the
mean entropy of pi_cur. Values, losses and gradients (current logits, values) must agree to 1e-6.

Conventions that differ, and how the tests deal with each:

- RLlib's surrogate ratio is ``clip(mu / pi_old, 0, 2) * pi_cur / mu``; ours is ``pi_cur / pi_old``. They
  agree whenever ``mu / pi_old <= 2``; RLlib has no option to drop that clip, so the port has one
  (``is_ratio_max=None``). The main tests draw inputs where the clip is inactive (and assert it), so the
  port runs exactly as RLlib; ``test_is_ratio_clip_is_the_one_difference`` makes it active and shows that
  RLlib's ratio is then smaller there, and that without the clip the two agree again.
- RLlib has two rho thresholds, ``clip_rho_threshold`` (vs) and ``clip_pg_rho_threshold`` (advantages);
  ours has one ``rho_bar`` for both, so the port gets ``rho_bar`` for both.
- RLlib fixes the trace cap ``c_bar`` at 1; ours has ``c_bar``. The port adds ``c_bar`` (the paper's
  c-bar); the ``c_bar != 1`` cases check against that addition, not against anything RLlib runs.
- RLlib clips ``exp(log_rho)``, ours clips ``log_rho`` at ``log(bar)`` before ``exp``: equal up to rounding.
- Episode ends: RLlib only has ``discount = gamma (1 - terminated)``; a time-limit truncation inside the
  window, bootstrapped on the true final observation's value, cannot be expressed there. The truncation test
  checks ours against the port run on each column split at the truncation, bootstrapping the first part on
  ``truncation_values``. ``lambda_`` (ours) has no RLlib counterpart and stays 1.
- Gradients: both detach vs and the advantages (V gets gradient only from the value loss) and pi_old;
  RLlib's loss mask (all ones here) and optional KL term are left out.
"""

import math
from typing import NamedTuple

import pytest
import torch as th
import torch.nn.functional as F
from reference_appo import ref_appo_loss, ref_vtrace

from sb3_ald.distributions import Categorical
from sb3_ald.losses import clipped_surrogate, vtrace

T, B, N_ACTIONS = 7, 3, 4
GAMMA = 0.97
CLIP = 0.2
VF_COEF = 0.5
ENT_COEF = 0.01
ATOL = 1e-6


class Batch(NamedTuple):
    logits: th.Tensor  # current policy [T, B, A]
    old_logits: th.Tensor  # target network [T, B, A]
    behaviour_logp: th.Tensor  # log mu(a) [T, B]
    actions: th.Tensor
    rewards: th.Tensor
    values: th.Tensor
    bootstrap: th.Tensor  # [B]
    terminations: th.Tensor


def make_batch(seed: int = 0, old_shift: th.Tensor | None = None) -> Batch:
    """Random float64 batch; the old policy is near mu and the current near the old, with terminations.

    ``old_shift`` [T, B] is subtracted from the old policy's logit of the chosen action (to make mu / pi_old
    large there).
    """
    g = th.Generator().manual_seed(seed)
    behaviour_logits = th.randn(T, B, N_ACTIONS, generator=g, dtype=th.float64)
    old_logits = behaviour_logits + 0.3 * th.randn(T, B, N_ACTIONS, generator=g, dtype=th.float64)
    logits = old_logits + 0.5 * th.randn(T, B, N_ACTIONS, generator=g, dtype=th.float64)
    probs = F.softmax(behaviour_logits, dim=-1).reshape(-1, N_ACTIONS)
    actions = th.multinomial(probs, 1, generator=g).reshape(T, B)
    if old_shift is not None:
        old_logits = old_logits - F.one_hot(actions, N_ACTIONS).to(th.float64) * old_shift.unsqueeze(-1)
    behaviour_logp = F.log_softmax(behaviour_logits, dim=-1).gather(-1, actions.unsqueeze(-1)).squeeze(-1)
    terminations = th.zeros(T, B, dtype=th.bool)
    terminations[2, 0] = True
    terminations[4, 1] = True
    terminations[6, 2] = True  # at the last step: the bootstrap must be ignored there
    return Batch(
        logits=logits,
        old_logits=old_logits,
        behaviour_logp=behaviour_logp,
        actions=actions,
        rewards=th.randn(T, B, generator=g, dtype=th.float64),
        values=th.randn(T, B, generator=g, dtype=th.float64),
        bootstrap=th.randn(B, generator=g, dtype=th.float64),
        terminations=terminations,
    )


class Terms(NamedTuple):
    total: th.Tensor
    policy_loss: th.Tensor
    vf_loss: th.Tensor
    entropy: th.Tensor
    vs: th.Tensor
    advantages: th.Tensor


def ours(batch: Batch, logits: th.Tensor, values: th.Tensor, rho_bar: float, c_bar: float) -> Terms:
    dist = Categorical(N_ACTIONS)
    logp = dist.log_prob(logits, batch.actions)
    old_logp = dist.log_prob(batch.old_logits, batch.actions)
    returns = vtrace(
        batch.behaviour_logp,
        old_logp,
        batch.rewards,
        values,
        batch.bootstrap,
        batch.terminations,
        th.zeros_like(batch.terminations),
        GAMMA,
        rho_bar=rho_bar,
        c_bar=c_bar,
    )
    policy_loss = clipped_surrogate(logp, old_logp, returns.advantages, CLIP).loss
    vf_loss = 0.5 * ((returns.vs - values) ** 2).mean()
    entropy = dist.entropy(logits).mean()
    total = policy_loss + VF_COEF * vf_loss - ENT_COEF * entropy
    return Terms(total, policy_loss, vf_loss, entropy, returns.vs, returns.advantages)


def reference(
    batch: Batch,
    logits: th.Tensor,
    values: th.Tensor,
    rho_bar: float,
    c_bar: float,
    is_ratio_max: float | None = 2.0,
) -> Terms:
    out = ref_appo_loss(
        logits=logits,
        old_logits=batch.old_logits,
        behaviour_log_probs=batch.behaviour_logp,
        actions=batch.actions,
        rewards=batch.rewards,
        values=values,
        bootstrap_value=batch.bootstrap,
        terminations=batch.terminations,
        gamma=GAMMA,
        clip_param=CLIP,
        vf_loss_coeff=VF_COEF,
        entropy_coeff=ENT_COEF,
        clip_rho_threshold=rho_bar,
        clip_pg_rho_threshold=rho_bar,
        c_bar=c_bar,
        is_ratio_max=is_ratio_max,
    )
    return Terms(out.total, out.policy_loss, out.vf_loss, out.entropy, out.vs, out.pg_advantages)


def evaluate(fn, batch: Batch, **kwargs) -> tuple[Terms, dict[str, tuple[th.Tensor, th.Tensor]]]:
    """The loss terms and, for each, its gradient w.r.t. (current logits, values), on fresh leaves."""
    logits = batch.logits.clone().requires_grad_(True)
    values = batch.values.clone().requires_grad_(True)
    terms = fn(batch, logits, values, **kwargs)
    grads = {}
    for name in ("total", "policy_loss", "vf_loss", "entropy"):
        g_logits, g_values = th.autograd.grad(
            getattr(terms, name), [logits, values], retain_graph=True, allow_unused=True
        )
        grads[name] = (
            th.zeros_like(logits) if g_logits is None else g_logits,
            th.zeros_like(values) if g_values is None else g_values,
        )
    return terms, grads


def assert_match(a: Terms, a_grads, b: Terms, b_grads) -> None:
    for name in Terms._fields:
        th.testing.assert_close(getattr(a, name), getattr(b, name), atol=ATOL, rtol=0, msg=name)
    for name, (g_logits, g_values) in a_grads.items():
        th.testing.assert_close(g_logits, b_grads[name][0], atol=ATOL, rtol=0, msg=f"d {name} / d logits")
        th.testing.assert_close(g_values, b_grads[name][1], atol=ATOL, rtol=0, msg=f"d {name} / d values")


def log_ratios(batch: Batch) -> tuple[th.Tensor, th.Tensor, th.Tensor]:
    """log(pi_old / mu), log(pi_cur / pi_old), log(mu / pi_old) of the chosen actions."""
    dist = Categorical(N_ACTIONS)
    old_logp = dist.log_prob(batch.old_logits, batch.actions)
    logp = dist.log_prob(batch.logits, batch.actions)
    return old_logp - batch.behaviour_logp, logp - old_logp, batch.behaviour_logp - old_logp


@pytest.mark.parametrize(
    ("rho_bar", "c_bar"),
    [(1.0, 1.0), (0.8, 1.0), (1.5, 1.0), (0.8, 0.7), (1.0, 1.3)],
)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_rllib_appo_port(seed: int, rho_bar: float, c_bar: float) -> None:
    batch = make_batch(seed)
    log_rho, log_ratio, log_mu_over_old = log_ratios(batch)
    # the inputs exercise what is being compared: rhos on both sides of the caps, ratios inside and
    # outside the clip range, and RLlib's is_ratio clip (mu / pi_old <= 2) inactive
    assert (log_rho > 0.0).any() and (log_rho < math.log(0.7)).any()
    outside = (log_ratio.exp() - 1.0).abs() > CLIP
    assert outside.any() and (~outside).any()
    assert log_mu_over_old.max() < math.log(2.0)

    ref, ref_grads = evaluate(reference, batch, rho_bar=rho_bar, c_bar=c_bar)
    got, got_grads = evaluate(ours, batch, rho_bar=rho_bar, c_bar=c_bar)
    assert_match(got, got_grads, ref, ref_grads)


def test_the_caps_change_the_result() -> None:
    """Guards the comparison above against being vacuous: rho_bar and c_bar each move the loss."""
    batch = make_batch(0)
    base, _ = evaluate(ours, batch, rho_bar=1.0, c_bar=1.0)
    for kwargs in ({"rho_bar": 0.8, "c_bar": 1.0}, {"rho_bar": 1.0, "c_bar": 0.7}):
        other, _ = evaluate(ours, batch, **kwargs)
        assert (other.vs - base.vs).abs().max() > 1e-3, kwargs
        assert abs((other.total - base.total).item()) > 1e-4, kwargs


def test_is_ratio_clip_is_the_one_difference() -> None:
    """Where mu / pi_old > 2 RLlib's ratio is 2 pi_cur / mu < pi_cur / pi_old; without the clip they agree."""
    shift = th.zeros(T, B, dtype=th.float64)
    shift[1, 0] = shift[3, 2] = shift[5, 1] = 2.5
    batch = make_batch(0, old_shift=shift)
    _, log_ratio, log_mu_over_old = log_ratios(batch)
    clipped = log_mu_over_old > math.log(2.0)
    assert clipped.sum() >= 3

    logits = batch.logits.clone().requires_grad_(True)
    faithful = ref_appo_loss(
        logits, batch.old_logits, batch.behaviour_logp, batch.actions, batch.rewards, batch.values,
        batch.bootstrap, batch.terminations, GAMMA, CLIP,
    )  # fmt: skip
    our_ratio = log_ratio.exp()
    th.testing.assert_close(faithful.ratio[~clipped], our_ratio[~clipped], atol=ATOL, rtol=0)
    assert (faithful.ratio[clipped] < our_ratio[clipped] - 1e-3).all()
    th.testing.assert_close(
        faithful.ratio[clipped], 2.0 * (our_ratio * log_mu_over_old.neg().exp())[clipped], atol=ATOL, rtol=0
    )

    # with the clip dropped the port is ours again, values and gradients
    ref, ref_grads = evaluate(reference, batch, rho_bar=1.0, c_bar=1.0, is_ratio_max=None)
    got, got_grads = evaluate(ours, batch, rho_bar=1.0, c_bar=1.0)
    assert_match(got, got_grads, ref, ref_grads)
    assert abs((faithful.policy_loss - got.policy_loss).item()) > 1e-4


@pytest.mark.parametrize("rho_bar", [1.0, 0.8])
def test_truncation_is_a_cut_bootstrapped_on_the_final_value(rho_bar: float) -> None:
    """RLlib cannot express a mid-window time limit; ours must equal the port on each piece of the cut."""
    batch = make_batch(3)
    g = th.Generator().manual_seed(7)
    truncations = th.zeros(T, B, dtype=th.bool)
    truncations[3, 1] = True
    truncations[1, 2] = True
    truncation_values = th.randn(T, B, generator=g, dtype=th.float64)
    log_rho, _, _ = log_ratios(batch)
    old_logp = log_rho + batch.behaviour_logp

    got = vtrace(
        batch.behaviour_logp, old_logp, batch.rewards, batch.values, batch.bootstrap, batch.terminations,
        truncations, GAMMA, truncation_values=truncation_values, rho_bar=rho_bar,
    )  # fmt: skip

    discounts = GAMMA * (1.0 - batch.terminations.to(th.float64))
    for b in range(B):
        cuts = [t + 1 for t in range(T) if truncations[t, b]]
        for start, end in zip([0, *cuts], [*cuts, T], strict=True):
            piece = slice(start, end)
            last = truncation_values[end - 1, b] if end < T else batch.bootstrap[b]
            ref = ref_vtrace(
                log_rho[piece, b : b + 1], discounts[piece, b : b + 1], batch.rewards[piece, b : b + 1],
                batch.values[piece, b : b + 1], last.reshape(1), rho_bar, rho_bar,
            )  # fmt: skip
            th.testing.assert_close(got.vs[piece, b : b + 1], ref.vs, atol=ATOL, rtol=0)
            th.testing.assert_close(got.advantages[piece, b : b + 1], ref.pg_advantages, atol=ATOL, rtol=0)


def test_clipped_surrogate_by_hand() -> None:
    """T=1, B=3, ratios 0.5, 1.0, 1.5, clip 0.2, advantages +1, -1, +2.

    per sample min(r A, clip(r, 0.8, 1.2) A):
      r=0.5, A=+1: min(0.5, 0.8) = 0.5    (the unclipped term: gradient r A = 0.5)
      r=1.0, A=-1: min(-1, -1)   = -1     (inside the range: gradient r A = -1)
      r=1.5, A=+2: min(3.0, 2.4) = 2.4    (clipped: no gradient)
    loss = -(0.5 - 1 + 2.4) / 3 = -1.9 / 3 = -0.633333...
    d loss / d log pi = -(r A) / 3 where unclipped: [-0.5 / 3, +1 / 3, 0] = [-1/6, 1/3, 0]
    clip_fraction = 2/3 (|r - 1| > 0.2 for 0.5 and 1.5)
    approx_kl = mean((r - 1) - log r) = ((-0.5 + ln 2) + 0 + (0.5 - ln 1.5)) / 3
              = (0.193147 + 0 + 0.094535) / 3 = 0.095894
    """
    old_log_probs = th.log(th.tensor([[0.2, 0.5, 0.4]], dtype=th.float64)).requires_grad_(True)
    log_probs = old_log_probs.detach() + th.log(th.tensor([[0.5, 1.0, 1.5]], dtype=th.float64))
    log_probs.requires_grad_(True)
    advantages = th.tensor([[1.0, -1.0, 2.0]], dtype=th.float64, requires_grad=True)

    out = clipped_surrogate(log_probs, old_log_probs, advantages, 0.2)
    assert out.loss.item() == pytest.approx(-1.9 / 3, abs=ATOL)
    assert out.clip_fraction.item() == pytest.approx(2 / 3, abs=ATOL)
    assert out.approx_kl.item() == pytest.approx(0.095894, abs=ATOL)
    assert out.approx_kl.item() == pytest.approx((math.log(2) - math.log(1.5)) / 3, abs=1e-12)

    g_logp, g_old, g_adv = th.autograd.grad(
        out.loss, [log_probs, old_log_probs, advantages], allow_unused=True
    )
    th.testing.assert_close(g_logp, th.tensor([[-1 / 6, 1 / 3, 0.0]], dtype=th.float64), atol=ATOL, rtol=0)
    assert g_old is None and g_adv is None  # the old policy and the advantages are constants
