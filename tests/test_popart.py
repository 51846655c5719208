import math

import pytest
import torch as th
from torch import nn

from sb3_ald.popart import PopArt


def make_popart(decay: float = 0.5, **kwargs) -> PopArt:
    th.manual_seed(0)
    return PopArt(3, decay=decay, **kwargs)


def test_initial_statistics_and_state_dict():
    popart = make_popart()
    assert popart.mean.item() == 0.0 and popart.std.item() == 1.0
    state = popart.state_dict()
    assert {"mu", "nu", "count", "linear.weight", "linear.bias"} <= set(state)


def test_update_hand_computed():
    popart = make_popart(decay=0.1)
    popart.update(th.tensor([1.0, 3.0]))
    # first update, step max(0.1, 1/1) = 1: mu = mean(1, 3) = 2;  nu = mean(1, 9) = 5;  sigma = 1
    assert math.isclose(popart.mean.item(), 2.0, rel_tol=1e-6)
    assert math.isclose(popart.nu.item(), 5.0, rel_tol=1e-6)
    assert math.isclose(popart.std.item(), 1.0, rel_tol=1e-6)
    popart.update(th.tensor([4.0]))
    # step max(0.1, 1/2) = 0.5: mu = 0.5 * 2 + 0.5 * 4 = 3;  nu = 0.5 * 5 + 0.5 * 16 = 10.5;
    # sigma = sqrt(10.5 - 9)
    assert math.isclose(popart.mean.item(), 3.0, rel_tol=1e-6)
    assert math.isclose(popart.std.item(), math.sqrt(1.5), rel_tol=1e-6)
    for _ in range(8):  # updates 3..10: steps 1/3 .. 1/10, a running average of the batch means
        popart.update(th.tensor([4.0]))
    assert math.isclose(popart.mean.item(), (2 + 9 * 4) / 10, rel_tol=1e-5)
    popart.update(th.tensor([0.0]))
    # update 11: 1/11 < decay, so the step is decay: mu = 0.9 * 3.8 + 0.1 * 0 = 3.42
    assert math.isclose(popart.mean.item(), 3.42, rel_tol=1e-5)
    assert popart.count.item() == 11


def test_update_rescales_layer_and_preserves_outputs():
    popart = make_popart()
    x = th.randn(5, 3)
    weight, bias = popart.linear.weight.detach().clone(), popart.linear.bias.detach().clone()
    before = popart.unnormalise(popart(x)).detach()
    popart.update(th.tensor([0.0, 4.0]))
    # mu' = 2, nu' = 8, sigma' = 2:  W' = sigma / sigma' W = W / 2;
    # b' = (sigma b + mu - mu') / sigma' = (b - 2) / 2
    assert math.isclose(popart.std.item(), 2.0, rel_tol=1e-6)
    assert th.allclose(popart.linear.weight, weight / 2.0)
    assert th.allclose(popart.linear.bias, (bias - 2.0) / 2.0)
    after = popart.unnormalise(popart(x)).detach()
    assert th.allclose(before, after, atol=1e-5)
    for _ in range(20):
        popart.update(th.randn(8) * 50 + 100)
    assert th.allclose(before, popart.unnormalise(popart(x)).detach(), rtol=1e-5, atol=1e-4)


def test_update_keeps_parameter_storage():
    popart = make_popart()
    popart.share_memory()
    tensors = [popart.linear.weight, popart.linear.bias, popart.mu, popart.nu]
    ids = [id(t) for t in tensors]
    ptrs = [t.data_ptr() for t in tensors]
    popart.update(th.tensor([1.0, 3.0]))
    now = [popart.linear.weight, popart.linear.bias, popart.mu, popart.nu]
    assert [id(t) for t in now] == ids
    assert [t.data_ptr() for t in now] == ptrs
    assert all(t.is_shared() for t in now)
    assert popart.linear.weight.requires_grad and not popart.linear.weight.grad_fn


def test_forward_shape_and_gradients():
    popart = make_popart()
    out = popart(th.randn(2, 5, 3))
    assert out.shape == (2, 5)
    out.sum().backward()
    assert popart.linear.weight.grad is not None
    assert not popart.mu.requires_grad


def test_normalise_unnormalise_and_value_loss():
    popart = make_popart()
    popart.mu.fill_(1.0)
    popart.nu.fill_(3.0)  # mu = 1, sigma = sqrt(3 - 1)
    # normalise(3) = (3 - 1) / sqrt(2) = sqrt(2);  unnormalise(sqrt(2)) = 3
    assert math.isclose(popart.normalise(th.tensor(3.0)).item(), math.sqrt(2.0), rel_tol=1e-6)
    assert math.isclose(popart.unnormalise(th.tensor(math.sqrt(2.0))).item(), 3.0, rel_tol=1e-6)
    pred = th.tensor([0.0, 1.0], requires_grad=True)
    targets = th.tensor([1.0, 3.0], requires_grad=True)
    loss = popart.normalised_value_loss(pred, targets)
    # normalised targets [0, sqrt(2)] -> 0.5 * mean(0, (sqrt(2) - 1)^2) = 0.25 * (3 - 2 sqrt(2)) = 0.0428932
    assert math.isclose(loss.item(), 0.25 * (3 - 2 * math.sqrt(2.0)), rel_tol=1e-5)
    assert th.autograd.grad(loss, [pred, targets], allow_unused=True)[1] is None
    with pytest.raises(ValueError, match="targets"):
        popart.normalised_value_loss(pred, targets[:1])


def test_variance_floor():
    popart = make_popart(eps=0.25)
    for _ in range(40):
        popart.update(th.zeros(4))
    # mu = nu = 0 after the first update, so the variance is floored at eps: sigma = sqrt(0.25)
    assert math.isclose(popart.std.item(), 0.5, rel_tol=1e-6)


def test_state_dict_round_trip():
    popart = make_popart()
    popart.update(th.tensor([1.0, 3.0]))
    restored = PopArt(3, decay=0.5)
    restored.load_state_dict(popart.state_dict())
    assert restored.mean.item() == popart.mean.item() and restored.std.item() == popart.std.item()
    x = th.randn(4, 3)
    assert th.equal(restored.unnormalise(restored(x)), popart.unnormalise(popart(x)))


def test_wraps_existing_linear():
    layer = nn.Linear(3, 1)
    popart = PopArt(3, linear=layer)
    assert popart.linear is layer
    with pytest.raises(ValueError, match="linear"):
        PopArt(4, linear=layer)
    with pytest.raises(ValueError, match="linear"):
        PopArt(3, linear=nn.Linear(3, 2))
    with pytest.raises(ValueError, match="bias"):
        PopArt(3, linear=nn.Linear(3, 1, bias=False))


def test_bad_arguments():
    for decay in (0.0, 1.0, -0.1):
        with pytest.raises(ValueError, match="decay"):
            PopArt(3, decay=decay)
    with pytest.raises(ValueError, match="eps"):
        PopArt(3, eps=0.0)
    with pytest.raises(ValueError, match="targets"):
        PopArt(3).update(th.zeros(0))
