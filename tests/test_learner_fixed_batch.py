"""The learner side computes what it computed before its speed changes, on a fixed batch: the loss, what
it logs, the online outputs, the value targets and every gradient (recorded by tests/learner_fixed_batch.py
with the code of 2026-12-21 before them: the gathered attention positions, the per-parameter Adam and the
per-gradient finite check)."""

import pytest
import torch as th
from golden import max_difference
from learner_fixed_batch import FIXED, RUNS, compute, load

# float32 sums in another order: a few ulps of values of order 1, more for the largest gradients
RELATIVE = 1e-5


@pytest.fixture(scope="module")
def fixed() -> dict:
    return th.load(FIXED, weights_only=False)


@pytest.mark.parametrize("name", RUNS)
def test_the_objective_computes_on_a_fixed_batch_what_it_computed_before(name, fixed):
    threads = th.get_num_threads()
    th.set_num_threads(1)
    try:
        recorded = fixed[name]
        got = compute(load(name, recorded["state"]), recorded["batch"])
    finally:
        th.set_num_threads(threads)
    want = recorded["computed"]
    assert set(got["grads"]) == set(want["grads"])
    # a metric logged since the recording computes nothing the update uses; every recorded one must stay
    assert set(want["stats"]) <= set(got["stats"]), sorted(set(want["stats"]) - set(got["stats"]))
    got["stats"] = {key: got["stats"][key] for key in want["stats"]}
    for key in ("loss", "stats", "value_targets", "logits", "values", "grads"):
        difference, where = max_difference(got[key], want[key])
        scale = max(max_difference(want[key], _zeros(want[key]))[0], 1.0)
        assert difference <= RELATIVE * scale, f"{name}: {key}{where} differs by {difference:.3g}"


def _zeros(nest):
    """A nest shaped like ``nest`` with zeros: the distance to it is the nest's largest magnitude."""
    if isinstance(nest, dict):
        return {key: _zeros(value) for key, value in nest.items()}
    return th.zeros_like(th.as_tensor(nest, dtype=th.float64))


def test_the_policies_adam_is_fused_and_steps_as_the_per_parameter_one():
    from learner_fixed_batch import build

    from sb3_ald.policies import fused_adam

    model = build("ald")
    learner = model.learner_model
    assert learner.optimizer.param_groups[0]["fused"] is True
    assert fused_adam(th.optim.Adam, {"foreach": True}) == {"foreach": True}  # a user's choice stays
    assert fused_adam(th.optim.SGD, {}) == {}
    params = [p.detach().clone().requires_grad_() for p in learner.parameters()]
    twins = [p.detach().clone().requires_grad_() for p in params]
    fused, loop = th.optim.Adam(params, lr=1e-3, fused=True), th.optim.Adam(twins, lr=1e-3, foreach=False)
    generator = th.Generator().manual_seed(0)
    for _ in range(5):
        for p, q in zip(params, twins, strict=True):
            p.grad = th.randn(p.shape, generator=generator)
            q.grad = p.grad.clone()
        fused.step()
        loop.step()
    assert max((p - q).abs().max().item() for p, q in zip(params, twins, strict=True)) < 1e-7


@pytest.mark.parametrize("name", ["ald", "ald-ppo"])
def test_the_transformer_learners_loss_traces_as_one_graph(name, fixed):
    """No branch on the data in the forward, V-trace or the objective, so ``torch.compile`` can fuse the
    whole loss (experiments/learner_compile.py --what loss); a graph break would split it again."""
    import torch._dynamo

    model = load(name, fixed[name]["state"])
    with torch._dynamo.config.patch(capture_scalar_outputs=True):  # the loss's .item() logging
        explained = torch._dynamo.explain(model.objective.loss)(fixed[name]["batch"])
    reasons = [reason.reason.splitlines()[0] for reason in explained.break_reasons]
    assert explained.graph_break_count == 0, reasons
    assert explained.graph_count == 1
