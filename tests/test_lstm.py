"""The LSTM over episodes (sb3_ald/lstm.py) against a step loop that masks the state where an episode
starts: outputs, final state and gradients, for the ways episodes fall in a sequence."""

import pytest
import torch as th
from torch import nn

from sb3_ald.lstm import cut_at_episode_starts, lstm_over_episodes, mask_lstm_state

T, B, F, H = 9, 4, 3, 5


def step_loop(lstm: nn.LSTM, features, episode_starts, state):
    h, c = state[0][0], state[1][0]
    outputs = []
    for t in range(features.shape[0]):
        h, c = mask_lstm_state((h, c), episode_starts[t])
        h, c = th.lstm_cell(
            features[t], (h, c), lstm.weight_ih_l0, lstm.weight_hh_l0, lstm.bias_ih_l0, lstm.bias_hh_l0
        )
        outputs.append(h)
    return th.stack(outputs), (h[None], c[None])


def starts_of(pattern: str) -> th.Tensor:
    starts = th.zeros(T, B)
    if pattern == "first step":
        starts[0, 1] = 1
    elif pattern == "one column":
        starts[4, 2] = 1
    elif pattern == "several":
        starts[0, 0] = starts[2, 0] = starts[3, 0] = starts[5, 1] = starts[8, 3] = starts[6, 0] = 1
    elif pattern == "every column":
        starts[3, 0] = starts[1, 1] = starts[7, 2] = starts[4, 3] = 1
    elif pattern == "every step":
        starts[:] = 1
    elif pattern == "random":
        starts = (th.rand(T, B, generator=th.Generator().manual_seed(3)) < 0.3).float()
    return starts


PATTERNS = ["none", "first step", "one column", "several", "every column", "every step", "random"]


@pytest.mark.parametrize("pattern", PATTERNS)
def test_one_call_computes_what_the_step_loop_computes(pattern):
    th.manual_seed(0)
    lstm = nn.LSTM(F, H)
    features = th.randn(T, B, F, requires_grad=True)
    state = tuple(th.randn(1, B, H, requires_grad=True) for _ in range(2))
    starts = starts_of(pattern)
    weights = th.randn(T, B, H)  # a loss on every output

    def loss_and_grads(run):
        outputs, (h, c) = run(lstm, features, starts, state)
        grads = th.autograd.grad((outputs * weights).sum(), [features, *state, *lstm.parameters()])
        return outputs, h, c, grads

    got, want = loss_and_grads(lstm_over_episodes), loss_and_grads(step_loop)
    for name, a, b in zip(["outputs", "h", "c"], got[:3], want[:3], strict=True):
        th.testing.assert_close(a, b, atol=1e-6, rtol=1e-5, msg=lambda m, name=name: f"{name}: {m}")
    assert not (got[1].requires_grad or got[2].requires_grad), "the final state is handed on detached"
    for index, (a, b) in enumerate(zip(got[3], want[3], strict=True)):
        th.testing.assert_close(
            a, b, atol=1e-5, rtol=1e-5, msg=lambda m, index=index: f"gradient {index}: {m}"
        )


def test_pieces_lay_each_step_out_once_and_start_after_each_cut():
    starts = starts_of("several")
    pieces = cut_at_episode_starts(starts)
    assert pieces is not None
    # column 0 starts at 0 (its first piece), 2, 3, 6; column 1 at 5; column 3 at 8: 4 + 5 pieces
    assert pieces.n_pieces == B + 5 and pieces.length == T
    assert len(set(pieces.write.tolist())) == T * B  # each step's output has a place of its own
    assert th.equal(pieces.read[pieces.write], th.arange(T * B))  # which reads that step
    assert pieces.cut_columns.tolist() == [0, 1, 3] and pieces.last_lengths.tolist() == [3, 4, 1]
    assert cut_at_episode_starts(starts_of("first step")) is None
