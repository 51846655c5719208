"""An LSTM over sequences whose columns start episodes at different steps, in one fused call.

A column's state is reset where its episode starts, so a sequence cannot go through ``nn.LSTM`` whole; a
step loop that masks the state costs a dozen small ops a step, forward and backward, where ``nn.LSTM``
runs its steps in C++. So each column is cut into pieces at its episode starts, the pieces become the
columns of one padded sequence (a piece after a cut starts from a zero state), and one ``nn.LSTM`` call
runs them all. The padding comes after a piece's last step, so it changes no output of the piece.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch as th
from torch import nn

#: an LSTM's state (h, c), each ``[1, B, H]``
LstmState = tuple[th.Tensor, th.Tensor]


def mask_lstm_state(state: LstmState, episode_starts: th.Tensor) -> LstmState:
    """Zero the columns that start an episode, of a state ``[1, B, H]`` or ``[B, H]``."""
    keep = (1.0 - episode_starts).reshape(-1, 1)
    return state[0] * keep, state[1] * keep


class Pieces(NamedTuple):
    """How ``[T, B]`` steps are laid out as ``[length, n_pieces]`` padded pieces, and back.

    Pieces ``0..B-1`` are the columns' first ones (they start from the given state), the others start
    from zeros.
    """

    read: th.Tensor  # [length * n_pieces]: the flat [T * B] step each padded position reads
    write: th.Tensor  # [T * B]: the flat [length * n_pieces] position that holds each step's output
    length: int
    n_pieces: int
    cut_columns: th.Tensor  # the columns cut after their first step
    last_lengths: th.Tensor  # the length of each one's last piece


def cut_at_episode_starts(episode_starts: th.Tensor) -> Pieces | None:
    """The pieces of ``[T, B]`` episode starts; None where no column starts after the first step."""
    n_steps, n_columns = episode_starts.shape
    starts = episode_starts[1:].nonzero().cpu().numpy()
    if not len(starts):
        return None
    rest_begin = starts[:, 0] + 1  # pieces after a cut, column-major so that a column's are in order
    rest_column = starts[:, 1]
    order = np.lexsort((rest_begin, rest_column))
    rest_begin, rest_column = rest_begin[order], rest_column[order]
    column = np.concatenate([np.arange(n_columns), rest_column])
    begin = np.concatenate([np.zeros(n_columns, dtype=np.int64), rest_begin])
    # a piece ends where the next one of its column begins, or at the sequence's end
    end, last = np.full(len(begin), n_steps), np.arange(n_columns)  # last: each column's last piece
    for index, (b, t) in enumerate(zip(rest_column, rest_begin, strict=True)):
        end[last[b]], last[b] = t, n_columns + index
    lengths = end - begin
    length, n_pieces = int(lengths.max()), len(begin)
    offset = np.arange(length)[:, None]
    step = np.minimum(begin[None] + offset, end[None] - 1)  # the padding repeats a piece's last step
    read = step * n_columns + column[None]
    write = np.empty(n_steps * n_columns, dtype=np.int64)
    valid = offset < lengths[None]
    write[read[valid]] = (offset * n_pieces + np.arange(n_pieces)[None])[valid]
    cut = np.flatnonzero(last >= n_columns)
    device = episode_starts.device
    return Pieces(
        th.as_tensor(read.reshape(-1), device=device),
        th.as_tensor(write, device=device),
        length,
        n_pieces,
        th.as_tensor(cut, device=device),
        th.as_tensor(lengths[last[cut]], device=device),
    )


def lstm_over_episodes(
    lstm: nn.LSTM, features: th.Tensor, episode_starts: th.Tensor, state: LstmState
) -> tuple[th.Tensor, LstmState]:
    """``lstm`` over ``[T, B, F]`` features from ``state``, reset where an episode starts: the outputs
    ``[T, B, H]`` and the final state, as a step loop that masks the state computes them. The final state
    is detached, as the GTrXL's memory is: a sequence hands it on to the next, and no gradient crosses."""
    n_steps, n_columns = episode_starts.shape
    if bool(episode_starts[0].any()):
        state = mask_lstm_state(state, episode_starts[0])
    pieces = cut_at_episode_starts(episode_starts)
    if pieces is None:
        outputs, (h, c) = lstm(features, state)
        return outputs, (h.detach(), c.detach())
    zeros = state[0].new_zeros(1, pieces.n_pieces - n_columns, state[0].shape[-1])
    start = th.cat([state[0], zeros], dim=1), th.cat([state[1], zeros], dim=1)
    flat = features.reshape(n_steps * n_columns, -1)
    padded = flat.index_select(0, pieces.read).view(pieces.length, pieces.n_pieces, -1)
    output, (_, c) = lstm(padded, start)
    outputs = output.reshape(pieces.length * pieces.n_pieces, -1).index_select(0, pieces.write)
    outputs = outputs.view(n_steps, n_columns, -1)
    with th.no_grad():
        final_state = _final_state(lstm, features, outputs.detach(), pieces, c[0].detach())
    return outputs, final_state


def _final_state(
    lstm: nn.LSTM, features: th.Tensor, outputs: th.Tensor, pieces: Pieces, c: th.Tensor
) -> LstmState:
    """Each column's state after its last step, from the outputs and the padded call's final cells.

    That call ends every piece at the padded length, so its final cells are a column's own only where
    the column is not cut (its one piece is the longest). A cut column's last piece starts from zero,
    and its final cell is what each step of the piece writes (``i * g``) times the forget gates of the
    steps after it: the gates come from the inputs and the outputs before each step, in one pass.
    """
    columns, lengths = pieces.cut_columns, pieces.last_lengths  # some column is cut: there are pieces
    span = int(lengths.max())
    offset = th.arange(span, device=outputs.device)[:, None]
    first = span - lengths[None]  # where each last piece begins, right-aligned in the span
    previous = outputs[-span - 1 : -1, columns] * (offset > first)[..., None]  # zero at a piece's start
    gates = nn.functional.linear(features[-span:, columns], lstm.weight_ih_l0, lstm.bias_ih_l0)
    gates = gates + nn.functional.linear(previous, lstm.weight_hh_l0, lstm.bias_hh_l0)
    in_gate, forget_gate, cell_gate, _ = gates.chunk(4, dim=-1)
    written = th.sigmoid(in_gate) * th.tanh(cell_gate) * (offset >= first)[..., None]
    forget = th.sigmoid(forget_gate)
    kept_after = th.cat([forget[1:].flip(0).cumprod(0).flip(0), th.ones_like(forget[:1])])
    final_c = c[: outputs.shape[1]].index_put((columns,), (written * kept_after).sum(0))
    return outputs[-1][None], final_c[None]
