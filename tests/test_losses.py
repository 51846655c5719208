import math

import pytest
import torch as th
import torch.nn.functional as F

from sb3_ald.distributions import Categorical, DiagGaussian
from sb3_ald.losses import (
    all_finite,
    categorical_kl,
    inverse_softplus,
    value_distillation_loss,
    vmpo_loss,
    vtrace,
)


def col(*xs: float) -> th.Tensor:
    """A [T, 1] float64 tensor."""
    return th.tensor(xs, dtype=th.float64).unsqueeze(1)


def no_dones(t: int, b: int = 1) -> th.Tensor:
    return th.zeros(t, b, dtype=th.bool)


# ----------------------------------------------------------------------------- V-trace


def naive_vtrace(
    mu_logp, pi_logp, rewards, values, bootstrap, term, trunc, trunc_values, gamma, rho_bar, c_bar
):
    """Reference: the forward-sum definition of V-trace, written with python floats.

    vs_t = V_t + sum_{s=t}^{end} gamma^(s-t) (prod_{i=t}^{s-1} c_i) delta_s, where the sum stops
    at the first episode end at or after t.
    """
    n_steps, n_envs = len(rewards), len(rewards[0])
    vs = [[0.0] * n_envs for _ in range(n_steps)]
    adv = [[0.0] * n_envs for _ in range(n_steps)]

    def after_step(t, b, following):
        """Value of the state after step t: 0 if terminated, V(final obs) if truncated."""
        if term[t][b]:
            return 0.0
        if trunc[t][b]:
            return trunc_values[t][b]
        return following[t + 1][b] if t + 1 < n_steps else bootstrap[b]

    for b in range(n_envs):
        ratio = [math.exp(pi_logp[t][b] - mu_logp[t][b]) for t in range(n_steps)]
        rho = [min(rho_bar, r) for r in ratio]
        c = [min(c_bar, r) for r in ratio]
        delta = [
            rho[t] * (rewards[t][b] + gamma * after_step(t, b, values) - values[t][b]) for t in range(n_steps)
        ]
        for t in range(n_steps):
            total, coef = 0.0, 1.0
            for s in range(t, n_steps):
                total += coef * delta[s]
                if term[s][b] or trunc[s][b]:
                    break
                coef *= gamma * c[s]
            vs[t][b] = values[t][b] + total
        for t in range(n_steps):
            adv[t][b] = rho[t] * (rewards[t][b] + gamma * after_step(t, b, vs) - values[t][b])
    return vs, adv


def test_vtrace_on_policy_equals_n_step_return():
    logp = col(-0.3, -1.2, -0.7)
    rewards = col(1.0, 2.0, 3.0)
    values = col(0.5, -1.0, 2.0)
    bootstrap = th.tensor([4.0], dtype=th.float64)
    out = vtrace(logp, logp, rewards, values, bootstrap, no_dones(3), no_dones(3), gamma=0.9)
    # On-policy vs_t is the n-step return bootstrapped from V(x_T) = 4, whatever the values:
    # vs_2 = 3 + 0.9 * 4                         = 6.6
    # vs_1 = 2 + 0.9 * 3 + 0.81 * 4              = 7.94
    # vs_0 = 1 + 0.9 * 2 + 0.81 * 3 + 0.729 * 4  = 8.146
    assert th.allclose(out.vs, col(8.146, 7.94, 6.6))
    # A_t = r_t + 0.9 * vs_{t+1} - V_t:
    # A_0 = 1 + 0.9 * 7.94 - 0.5 = 7.646;  A_1 = 2 + 0.9 * 6.6 + 1 = 8.94;  A_2 = 3 + 0.9 * 4 - 2 = 4.6
    assert th.allclose(out.advantages, col(7.646, 8.94, 4.6))


def test_vtrace_lambda_on_policy_gives_td_lambda_returns_and_gae():
    """With lambda < 1 on-policy, vs are TD(lambda) returns and the advantages GAE(lambda), episode ends
    and time-limit bootstraps included; lambda 1 is the n-step case above."""
    gamma, lam, n_steps, n_seqs = 0.9, 0.7, 7, 3
    generator = th.Generator().manual_seed(0)
    rewards, values = th.randn(2, n_steps, n_seqs, generator=generator, dtype=th.float64)
    bootstrap = th.randn(n_seqs, generator=generator, dtype=th.float64)
    terminations, truncations = no_dones(n_steps, n_seqs), no_dones(n_steps, n_seqs)
    terminations[2, 1] = truncations[4, 2] = True
    truncation_values = th.full((n_steps, n_seqs), 5.0, dtype=th.float64)
    logp = th.zeros(n_steps, n_seqs, dtype=th.float64)
    out = vtrace(
        logp,
        logp,
        rewards,
        values,
        bootstrap,
        terminations,
        truncations,
        gamma,
        truncation_values,
        lambda_=lam,
    )
    next_values = th.cat([values[1:], bootstrap[None]])
    next_values = th.where(terminations, 0.0, th.where(truncations, truncation_values, next_values))
    gae, acc = th.zeros_like(values), th.zeros(n_seqs, dtype=th.float64)
    for t in reversed(range(n_steps)):
        delta = rewards[t] + gamma * next_values[t] - values[t]
        acc = delta + gamma * lam * ~(terminations[t] | truncations[t]) * acc
        gae[t] = acc
    assert th.allclose(out.advantages, gae)
    assert th.allclose(out.vs, values + gae)
    with pytest.raises(ValueError, match="lambda_"):
        vtrace(logp, logp, rewards, values, bootstrap, terminations, truncations, gamma, lambda_=1.5)


def off_policy_example(rho_bar: float, c_bar: float):
    # pi/mu = 2 at t=0 and 0.5 at t=1; rewards [1, 2], V = [1, 1], V(x_T) = 2, gamma = 0.5
    behaviour = col(math.log(0.25), math.log(0.5))
    target = col(math.log(0.5), math.log(0.25))
    return vtrace(
        behaviour,
        target,
        col(1.0, 2.0),
        col(1.0, 1.0),
        th.tensor([2.0], dtype=th.float64),
        no_dones(2),
        no_dones(2),
        gamma=0.5,
        rho_bar=rho_bar,
        c_bar=c_bar,
    )


def test_vtrace_off_policy_clipping():
    out = off_policy_example(rho_bar=1.0, c_bar=1.0)
    # rho = c = [min(1, 2), min(1, 0.5)] = [1, 0.5]
    # delta_1 = 0.5 * (2 + 0.5 * 2 - 1) = 1      -> vs_1 = 1 + 1 = 2
    # delta_0 = 1 * (1 + 0.5 * 1 - 1) = 0.5
    # vs_0 = V_0 + delta_0 + 0.5 * c_0 * (vs_1 - V_1) = 1 + 0.5 + 0.5 * 1 * 1 = 2
    assert th.allclose(out.vs, col(2.0, 2.0))
    # A_0 = 1 * (1 + 0.5 * vs_1 - 1) = 1;  A_1 = 0.5 * (2 + 0.5 * 2 - 1) = 1
    assert th.allclose(out.advantages, col(1.0, 1.0))


def test_vtrace_rho_bar_and_c_bar_clip_separately():
    out = off_policy_example(rho_bar=1.5, c_bar=1.0)
    # rho_0 = 1.5, c_0 = 1; t=1 unchanged (vs_1 = 2)
    # vs_0 = 1 + 1.5 * 0.5 + 0.5 * 1 * 1 = 2.25;  A_0 = 1.5 * (1 + 0.5 * 2 - 1) = 1.5
    assert th.allclose(out.vs, col(2.25, 2.0))
    assert th.allclose(out.advantages, col(1.5, 1.0))
    out = off_policy_example(rho_bar=2.0, c_bar=2.0)
    # rho_0 = c_0 = 2: vs_0 = 1 + 2 * 0.5 + 0.5 * 2 * 1 = 3
    assert th.allclose(out.vs, col(3.0, 2.0))
    out = off_policy_example(rho_bar=10.0, c_bar=1.0)
    # ratios below rho_bar are not clipped: rho_0 = 2 -> vs_0 = 1 + 2 * 0.5 + 0.5 = 2.5
    assert th.allclose(out.vs, col(2.5, 2.0))


def test_vtrace_termination_vs_truncation():
    # Three envs, two steps, on-policy, gamma = 0.9, all rewards 1, V = [0, 5], V(x_T) = 2.
    # The episode ends after t=0: env 0 terminates, env 1 is truncated with V(final obs) = 10,
    # env 2 is both (termination wins). V_1 = 5 belongs to the next episode and must not leak.
    logp = th.zeros(2, 3, dtype=th.float64)
    rewards = th.ones(2, 3, dtype=th.float64)
    values = th.tensor([[0.0, 0.0, 0.0], [5.0, 5.0, 5.0]], dtype=th.float64)
    bootstrap = th.full((3,), 2.0, dtype=th.float64)
    terminations = th.tensor([[True, False, True], [False, False, False]])
    truncations = th.tensor([[False, True, True], [False, False, False]])
    truncation_values = th.tensor([[-7.0, 10.0, 10.0], [-7.0, -7.0, -7.0]], dtype=th.float64)
    out = vtrace(logp, logp, rewards, values, bootstrap, terminations, truncations, 0.9, truncation_values)
    # vs_1 = 1 + 0.9 * 2 = 2.8 everywhere; vs_0: terminated 1 + 0 = 1, truncated 1 + 0.9 * 10 = 10
    expected_vs = th.tensor([[1.0, 10.0, 1.0], [2.8, 2.8, 2.8]], dtype=th.float64)
    assert th.allclose(out.vs, expected_vs)
    # A_0 = 1 + 0.9 * {0, 10, 0} - 0;  A_1 = 1 + 0.9 * 2 - 5 = -2.2
    expected_adv = th.tensor([[1.0, 10.0, 1.0], [-2.2, -2.2, -2.2]], dtype=th.float64)
    assert th.allclose(out.advantages, expected_adv)


def test_vtrace_matches_naive_reference():
    gen = th.Generator().manual_seed(0)
    n_steps, n_envs = 7, 4
    shape = (n_steps, n_envs)
    mu_logp = -th.rand(shape, generator=gen, dtype=th.float64) * 2
    pi_logp = -th.rand(shape, generator=gen, dtype=th.float64) * 2
    rewards = th.randn(shape, generator=gen, dtype=th.float64)
    values = th.randn(shape, generator=gen, dtype=th.float64)
    bootstrap = th.randn(n_envs, generator=gen, dtype=th.float64)
    term = th.rand(shape, generator=gen) < 0.15
    trunc = th.rand(shape, generator=gen) < 0.15
    trunc_values = th.randn(shape, generator=gen, dtype=th.float64)
    assert term.any() and trunc.any()
    for rho_bar, c_bar in ((1.0, 1.0), (1.5, 0.8)):
        out = vtrace(
            mu_logp, pi_logp, rewards, values, bootstrap, term, trunc, 0.95, trunc_values, rho_bar, c_bar
        )
        ref_vs, ref_adv = naive_vtrace(
            mu_logp.tolist(),
            pi_logp.tolist(),
            rewards.tolist(),
            values.tolist(),
            bootstrap.tolist(),
            term.tolist(),
            trunc.tolist(),
            trunc_values.tolist(),
            0.95,
            rho_bar,
            c_bar,
        )
        assert th.allclose(out.vs, th.tensor(ref_vs, dtype=th.float64))
        assert th.allclose(out.advantages, th.tensor(ref_adv, dtype=th.float64))


def test_vtrace_outputs_have_no_grad():
    values = th.tensor([[1.0], [2.0]], requires_grad=True)
    target = th.tensor([[-0.5], [-0.1]], requires_grad=True)
    behaviour = th.tensor([[-0.7], [-0.2]])
    out = vtrace(behaviour, target, th.ones(2, 1), values, th.zeros(1), no_dones(2), no_dones(2), 0.99)
    assert not out.vs.requires_grad
    assert not out.advantages.requires_grad


def test_vtrace_bad_arguments():
    logp, x, boot, dones = th.zeros(2, 1), th.ones(2, 1), th.zeros(1), no_dones(2)
    trunc = th.tensor([[True], [False]])
    with pytest.raises(ValueError, match="truncation_values"):
        vtrace(logp, logp, x, x, boot, dones, trunc, 0.9)
    with pytest.raises(ValueError, match="rho_bar"):
        vtrace(logp, logp, x, x, boot, dones, dones, 0.9, rho_bar=0.0)
    with pytest.raises(ValueError, match="c_bar"):
        vtrace(logp, logp, x, x, boot, dones, dones, 0.9, c_bar=-1.0)
    with pytest.raises(ValueError, match="gamma"):
        vtrace(logp, logp, x, x, boot, dones, dones, 1.5)
    with pytest.raises(ValueError, match="rewards"):
        vtrace(logp, logp, th.ones(3, 1), x, boot, dones, dones, 0.9)
    with pytest.raises(ValueError, match="bootstrap_value"):
        vtrace(logp, logp, x, x, th.zeros(2), dones, dones, 0.9)


# ----------------------------------------------------------------------------- V-MPO

LOG_075, LOG_025 = math.log(0.75), math.log(0.25)
E = math.e


def vmpo_example(eta: float = 1.0, alpha: float = 2.0, **kwargs):
    """4 samples, 2 actions.

    pi rows: [.5, .5], [.75, .25], [.5, .5], [.25, .75]; target pi is uniform everywhere.
    actions [0, 0, 1, 0] -> log pi(a|s) = [log .5, log .75, log .5, log .25]
    advantages [1, 3, 0, 2] -> the top half is samples 1 (A=3) and 3 (A=2).
    """
    logits = th.tensor(
        [[0.0, 0.0], [math.log(3.0), 0.0], [0.0, 0.0], [0.0, math.log(3.0)]], requires_grad=True
    )
    target_logits = th.zeros(4, 2, requires_grad=True)
    actions = th.tensor([0, 0, 1, 0])
    advantages = th.tensor([1.0, 3.0, 0.0, 2.0])
    eta_param = th.tensor(inverse_softplus(eta), requires_grad=True)
    alpha_param = th.tensor(inverse_softplus(alpha), requires_grad=True)
    out = vmpo_loss(
        Categorical(2), logits, target_logits, actions, advantages, eta_param, alpha_param, **kwargs
    )
    return out, logits, target_logits, eta_param, alpha_param


# psi = softmax([3, 2]) = [e / (e + 1), 1 / (e + 1)]
PSI = (E / (E + 1), 1 / (E + 1))
# KL(uniform || [.75, .25]) = .5 log(.5/.75) + .5 log(.5/.25) = .5 log(4/3); rows 0 and 2 are 0
KL = (0.5 * math.log(4 / 3) * 2) / 4


def test_vmpo_hand_computed_values():
    out, *_ = vmpo_example()
    assert out.selected.tolist() == [False, True, False, True]
    assert th.allclose(out.weights, th.tensor([0.0, PSI[0], 0.0, PSI[1]]))
    # -(psi_1 log .75 + psi_3 log .25) = 0.7311 * 0.2877 + 0.2689 * 1.3863 = 0.5831
    assert math.isclose(out.policy_loss.item(), -(PSI[0] * LOG_075 + PSI[1] * LOG_025), rel_tol=1e-5)
    assert math.isclose(out.policy_loss.item(), 0.583149, rel_tol=1e-5)
    # eta * eps_eta + eta * log(mean(e^3, e^2)) = 0.1 + 2 + log((e + 1) / 2) = 2.720115
    assert math.isclose(out.eta_loss.item(), 0.1 + 2 + math.log((E + 1) / 2), rel_tol=1e-5)
    assert math.isclose(out.kl.item(), KL, rel_tol=1e-5)  # 0.0719205
    # the value of the Lagrangian is alpha * KL + alpha * (eps_alpha - KL) = alpha * eps_alpha = 0.008
    assert math.isclose(out.alpha_loss.item(), 2 * 0.004, rel_tol=1e-4)
    assert math.isclose(out.eta.item(), 1.0, rel_tol=1e-5)
    assert math.isclose(out.alpha.item(), 2.0, rel_tol=1e-5)
    expected_total = out.policy_loss + out.eta_loss + out.alpha_loss
    assert th.allclose(out.total, expected_total)


def test_vmpo_importance_weights_enter_the_e_step_by_hand():
    # samples 1 (A=3) and 3 (A=2) are still the top half: the weights do not change the selection
    log_w = th.tensor([math.log(0.1), 0.0, math.log(0.1), -1.0])
    out, *_ = vmpo_example(log_weights=log_w)
    assert out.selected.tolist() == [False, True, False, True]
    # psi = softmax([3 + 0, 2 - 1]) = [e^2, 1] / (e^2 + 1)
    psi = (E**2 / (E**2 + 1), 1 / (E**2 + 1))
    assert th.allclose(out.weights, th.tensor([0.0, psi[0], 0.0, psi[1]]))
    assert math.isclose(out.policy_loss.item(), -(psi[0] * LOG_075 + psi[1] * LOG_025), rel_tol=1e-5)
    # eta * eps_eta + eta * log(mean(w * exp(A / eta))) = 0.1 + log((e^3 + e^-1 e^2) / 2)
    assert math.isclose(out.eta_loss.item(), 0.1 + math.log((E**3 + E) / 2), rel_tol=1e-5)
    # zero log weights are the plain E-step
    plain, *_ = vmpo_example()
    unit, *_ = vmpo_example(log_weights=th.zeros(4))
    assert th.allclose(plain.total, unit.total)
    with pytest.raises(ValueError, match="log_weights shape"):
        vmpo_example(log_weights=th.zeros(3))


def test_vmpo_dual_gradients_by_hand():
    out, logits, _, eta_param, alpha_param = vmpo_example()
    (g_eta,) = th.autograd.grad(out.eta_loss, eta_param)
    # d/d eta = eps_eta + log(mean exp(A/eta)) - sum psi A / eta = 0.1 + 2.620115 - (3 psi_1 + 2 psi_3)
    # times d softplus / d param = sigmoid(param) = 1 - exp(-eta) = 1 - 1/e
    d_eta = 0.1 + 2 + math.log((E + 1) / 2) - (3 * PSI[0] + 2 * PSI[1])
    assert math.isclose(g_eta.item(), d_eta * (1 - 1 / E), rel_tol=1e-4)  # -0.0069178

    g_alpha, g_logits = th.autograd.grad(out.alpha_loss, [alpha_param, logits])
    # only the dual part reaches alpha: (eps_alpha - KL) * sigmoid(param), sigmoid = 1 - exp(-2)
    assert math.isclose(g_alpha.item(), (0.004 - KL) * (1 - math.exp(-2)), rel_tol=1e-4)
    # only the KL part reaches pi: alpha * d mean KL / d logits = alpha * (pi - pi_target) / N
    pi = th.tensor([[0.5, 0.5], [0.75, 0.25], [0.5, 0.5], [0.25, 0.75]])
    assert th.allclose(g_logits, 2.0 * (pi - 0.5) / 4, atol=1e-6)


def test_vmpo_gradient_structure():
    out, logits, target_logits, eta_param, alpha_param = vmpo_example()
    params = [logits, target_logits, eta_param, alpha_param]

    def grads(loss):
        return th.autograd.grad(loss, params, retain_graph=True, allow_unused=True)

    g_logits, g_target, g_eta, g_alpha = grads(out.policy_loss)
    assert g_logits is not None and g_eta is None and g_alpha is None and g_target is None
    g_logits, g_target, g_eta, g_alpha = grads(out.eta_loss)
    assert g_logits is None and g_eta is not None and g_alpha is None and g_target is None
    g_logits, g_target, g_eta, g_alpha = grads(out.kl)
    assert g_logits is not None and g_eta is None and g_alpha is None and g_target is None
    g_logits, g_target, g_eta, g_alpha = grads(out.alpha_loss)
    assert g_logits is not None and g_eta is None and g_alpha is not None and g_target is None


def test_vmpo_stable_with_tiny_eta_and_huge_advantages():
    logits = th.randn(4, 3, generator=th.Generator().manual_seed(0), requires_grad=True)
    eta_param = th.tensor(-20.0, requires_grad=True)  # eta = softplus(-20) + 1e-8 ~ 1.2e-8
    alpha_param = th.tensor(0.0, requires_grad=True)
    advantages = th.tensor([1e6, -1e6, 5e5, 0.0])
    out = vmpo_loss(
        Categorical(3), logits, logits.detach(), th.tensor([0, 1, 2, 0]), advantages, eta_param, alpha_param
    )
    grads = th.autograd.grad(out.total, [logits, eta_param, alpha_param])
    assert th.isfinite(out.total) and all(th.isfinite(g).all() for g in grads)
    # psi puts all weight on the best sample; eta * log(mean exp(A / eta)) -> max(A) - eta log 2 ~ 1e6
    assert th.allclose(out.weights, th.tensor([1.0, 0.0, 0.0, 0.0]))
    assert math.isclose(out.eta_loss.item(), 1e6, rel_tol=1e-6)


def test_vmpo_ties_select_exactly_top_fraction():
    logits = th.zeros(4, 2, requires_grad=True)
    eta_param = th.tensor(inverse_softplus(0.5))
    actions, advantages = th.zeros(4, dtype=th.long), th.ones(4)
    out = vmpo_loss(Categorical(2), logits, logits.detach(), actions, advantages, eta_param, th.tensor(0.0))
    assert out.selected.sum().item() == 2
    assert th.allclose(out.weights.sum(), th.tensor(1.0))
    assert sorted(out.weights.tolist()) == pytest.approx([0.0, 0.0, 0.5, 0.5])
    # all A = 1: eta * eps_eta + eta * log(mean(exp(1 / eta))) = 0.5 * 0.1 + 1 = 1.05
    assert math.isclose(out.eta_loss.item(), 1.05, rel_tol=1e-5)


def test_vmpo_top_fraction_counts():
    def n_selected(n: int, top_fraction: float) -> int:
        logits = th.zeros(n, 2)
        out = vmpo_loss(
            Categorical(2),
            logits,
            logits,
            th.zeros(n, dtype=th.long),
            th.arange(n, dtype=th.float32),
            th.tensor(0.0),
            th.tensor(0.0),
            top_fraction=top_fraction,
        )
        # the selected samples are always the highest advantages
        assert out.selected.nonzero().squeeze(-1).tolist() == list(range(n - int(out.selected.sum()), n))
        return int(out.selected.sum())

    assert n_selected(5, 0.5) == 2  # floor(2.5)
    assert n_selected(10, 0.3) == 3  # 0.3 * 10 = 3.0000000000000004 in floating point
    assert n_selected(3, 0.1) == 1  # at least one sample
    assert n_selected(4, 1.0) == 4


def test_vmpo_mask_excludes_samples():
    # The hand example plus two masked samples with huge advantages and a different target policy.
    ref, *_ = vmpo_example()
    logits = th.tensor(
        [[0.0, 0.0], [math.log(3.0), 0.0], [5.0, -5.0], [0.0, 0.0], [0.0, math.log(3.0)], [-5.0, 5.0]],
        requires_grad=True,
    )
    target_logits = th.tensor([[0.0, 0.0]] * 2 + [[-9.0, 9.0]] + [[0.0, 0.0]] * 2 + [[9.0, -9.0]])
    actions = th.tensor([0, 0, 0, 1, 0, 1])
    advantages = th.tensor([1.0, 3.0, 100.0, 0.0, 2.0, 50.0])
    mask = th.tensor([True, True, False, True, True, False])
    out = vmpo_loss(
        Categorical(2),
        logits,
        target_logits,
        actions,
        advantages,
        th.tensor(inverse_softplus(1.0)),
        th.tensor(inverse_softplus(2.0)),
        mask=mask,
    )
    assert out.selected.tolist() == [False, True, False, False, True, False]
    for name in ("policy_loss", "eta_loss", "kl", "alpha_loss", "total"):
        assert th.allclose(getattr(out, name), getattr(ref, name)), name
    (g_logits,) = th.autograd.grad(out.total, logits)
    assert th.all(g_logits[~mask] == 0)


def test_vmpo_flattens_leading_dims():
    ref, *_ = vmpo_example()
    logits = th.tensor([[0.0, 0.0], [math.log(3.0), 0.0], [0.0, 0.0], [0.0, math.log(3.0)]]).reshape(2, 2, 2)
    out = vmpo_loss(
        Categorical(2),
        logits,
        th.zeros(2, 2, 2),
        th.tensor([[0, 0], [1, 0]]),
        th.tensor([[1.0, 3.0], [0.0, 2.0]]),
        th.tensor(inverse_softplus(1.0)),
        th.tensor(inverse_softplus(2.0)),
    )
    assert th.allclose(out.total, ref.total)
    assert out.selected.shape == (4,)


def test_vmpo_bad_arguments():
    logits, acts, adv, p = th.zeros(4, 2), th.zeros(4, dtype=th.long), th.zeros(4), th.tensor(0.0)
    with pytest.raises(ValueError, match="eps_eta"):
        vmpo_loss(Categorical(2), logits, logits, acts, adv, p, p, eps_eta=0.0)
    with pytest.raises(ValueError, match="eps_alpha"):
        vmpo_loss(Categorical(2), logits, logits, acts, adv, p, p, eps_alpha=-1.0)
    for top_fraction in (0.0, 1.5):
        with pytest.raises(ValueError, match="top_fraction"):
            vmpo_loss(Categorical(2), logits, logits, acts, adv, p, p, top_fraction=top_fraction)
    with pytest.raises(ValueError, match="advantages"):
        vmpo_loss(Categorical(2), logits, logits, acts, th.zeros(3), p, p)
    with pytest.raises(ValueError, match="mask"):
        vmpo_loss(Categorical(2), logits, logits, acts, adv, p, p, mask=th.zeros(4, dtype=th.bool))


def test_vmpo_bad_distribution_arguments():
    logits, acts, adv, p = th.zeros(4, 2), th.zeros(4, dtype=th.long), th.zeros(4), th.tensor(0.0)
    with pytest.raises(ValueError, match="logits"):
        vmpo_loss(Categorical(3), logits, logits, acts, adv, p, p)
    with pytest.raises(ValueError, match="actions"):
        vmpo_loss(Categorical(2), logits, logits, th.zeros(4, 1, dtype=th.long), adv, p, p)
    with pytest.raises(ValueError, match="alpha_param"):
        vmpo_loss(Categorical(2), logits, logits, acts, adv, p, th.zeros(2))
    with pytest.raises(ValueError, match="eps_alpha"):
        vmpo_loss(Categorical(2), logits, logits, acts, adv, p, p, eps_alpha=(0.1, 0.1))
    # a Gaussian has two trust-region parts: alpha_param [2], eps_alpha one float or two
    gaussian, box_acts = DiagGaussian(1), th.zeros(4, 1)
    with pytest.raises(ValueError, match="alpha_param"):
        vmpo_loss(gaussian, logits, logits, box_acts, adv, p, p)
    with pytest.raises(ValueError, match="eps_alpha"):
        vmpo_loss(gaussian, logits, logits, box_acts, adv, p, th.zeros(2), eps_alpha=(0.1, 0.0))
    out = vmpo_loss(gaussian, logits, logits, box_acts, adv, p, th.zeros(2), eps_alpha=0.1)
    assert out.kl.shape == (2,) and math.isclose(out.alpha_loss.item(), 2 * math.log(2) * 0.1, rel_tol=1e-6)


def test_inverse_softplus():
    # softplus^-1(1) = log(e - 1) = 0.5413249
    assert math.isclose(inverse_softplus(1.0), math.log(E - 1))
    for x in (1e-3, 1.0, 30.0, 100.0):
        y = th.tensor(inverse_softplus(x), dtype=th.float64)
        assert math.isclose(F.softplus(y).item(), x, rel_tol=1e-9)
    with pytest.raises(ValueError, match="x"):
        inverse_softplus(0.0)


# ----------------------------------------------------------------------------- KL and distillation


def test_categorical_kl():
    p = th.tensor([[0.0, 0.0], [1000.0, 0.0], [1.0, 2.0]])
    q = th.tensor([[math.log(3.0), 0.0], [0.0, 1000.0], [1.0, 2.0]])
    kl = categorical_kl(p, q)
    # row 0: .5 log(.5/.75) + .5 log(.5/.25) = .5 log(4/3); row 1: ~1 * (0 - (-1000)); row 2: same dists
    assert th.allclose(kl, th.tensor([0.5 * math.log(4 / 3), 1000.0, 0.0]), atol=1e-5)


def test_value_distillation_loss():
    student = th.tensor([1.0, 2.0, 3.0], requires_grad=True)
    teacher = th.tensor([2.0, 2.0, 5.0], requires_grad=True)
    loss = value_distillation_loss(student, teacher)
    # 0.5 * mean(1, 0, 4) = 5 / 6
    assert math.isclose(loss.item(), 5 / 6, rel_tol=1e-6)
    g_student, g_teacher = th.autograd.grad(loss, [student, teacher], allow_unused=True)
    assert g_teacher is None
    assert th.allclose(g_student, th.tensor([-1.0, 0.0, -2.0]) / 3)  # (student - teacher) / N
    masked = value_distillation_loss(student, teacher, mask=th.tensor([True, False, False]))
    assert math.isclose(masked.item(), 0.5, rel_tol=1e-6)
    with pytest.raises(ValueError, match="teacher_values"):
        value_distillation_loss(student, teacher[:2])


def test_all_finite_sees_one_nan_or_infinity_among_many_and_is_not_fooled_by_huge_finite_values():
    tensors = [th.randn(64, 64) for _ in range(20)] + [th.tensor(0.5), None]
    assert all_finite(tensors) and all_finite([]) and all_finite([None])
    for bad in (float("nan"), float("inf"), -float("inf")):
        broken = [t.clone() if t is not None else None for t in tensors]
        broken[7][3, 5] = bad
        assert not all_finite(broken), bad
    huge = [th.full((8,), 1e30), th.tensor(-3e38)]  # their norm overflows float32; every value is finite
    assert all_finite(huge)
