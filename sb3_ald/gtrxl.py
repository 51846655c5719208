"""Gated Transformer-XL (Parisotto et al., 2019, "Stabilizing Transformers for Reinforcement Learning").

Pure PyTorch, time-major (``[T, B, ...]``) like Stable-Baselines3's recurrent policies. Each layer keeps
the last ``mem_len`` hidden states that entered it as a detached memory, attends over
``concat(memory, segment)`` with Transformer-XL relative positional attention, and never lets
attention cross an episode boundary.
"""

from typing import NamedTuple

import torch as th
import torch.nn.functional as F
from torch import nn


class GTrXLMemory(NamedTuple):
    """
    Recurrent state of a :class:`GTrXL`, carried between calls.

    :param states: Hidden states that entered each layer, oldest first, always detached, shape
        ``[n_layers, mem_len, batch_size, d_model]``; with an input convolution, the embedded inputs
        it reads come first, so ``[n_layers + 1, ...]``.
    :param valid: ``valid[j, b]`` is True iff memory slot ``j`` of column ``b`` belongs to the episode
        that column ``b`` was in at its last step, shape ``[mem_len, batch_size]``. Attention is masked
        with it (zeroing ``states`` would not suffice: zeroed keys still draw attention through the
        positional term).
    """

    states: th.Tensor
    valid: th.Tensor

    def select(self, batch_idx: th.Tensor | slice | int | list[int]) -> "GTrXLMemory":
        """Memory of the given batch columns (``tuple.index`` is taken, hence the name)."""
        if isinstance(batch_idx, int):
            batch_idx = [batch_idx]
        return GTrXLMemory(self.states[:, :, batch_idx], self.valid[:, batch_idx])

    def to(self, device: th.device | str) -> "GTrXLMemory":
        return GTrXLMemory(self.states.to(device), self.valid.to(device))


class GRUGate(nn.Module):
    """
    GRU-type gating layer ``g(x, y)`` replacing the residual connection ``x + y``.

    ``r = sigmoid(W_r y + U_r x)``, ``z = sigmoid(W_z y + U_z x - b_g)``,
    ``h = tanh(W_g y + U_g (r * x))``, ``g = (1 - z) * x + z * h``.
    A positive ``gate_bias`` ``b_g`` keeps ``z`` small at init, so the layer starts close to the identity.

    :param dim: Feature dimension of ``x`` and ``y``.
    :param gate_bias: The fixed bias ``b_g`` subtracted in the update gate.
    """

    def __init__(self, dim: int, gate_bias: float) -> None:
        super().__init__()
        self.w = nn.Linear(dim, 3 * dim, bias=False)
        self.u_rz = nn.Linear(dim, 2 * dim, bias=False)
        self.u_g = nn.Linear(dim, dim, bias=False)
        self.gate_bias = gate_bias

    def forward(self, x: th.Tensor, y: th.Tensor) -> th.Tensor:
        w_r, w_z, w_g = self.w(y).chunk(3, dim=-1)
        u_r, u_z = self.u_rz(x).chunk(2, dim=-1)
        r = th.sigmoid(w_r + u_r)
        z = th.sigmoid(w_z + u_z - self.gate_bias)
        h = th.tanh(w_g + self.u_g(r * x))
        return x + z * (h - x)


def relative_shift(scores: th.Tensor) -> th.Tensor:
    """Scores by distance ``[..., T, K]`` (``K - 1 .. 0``) to scores by key: ``out[..., t, k]`` is the score
    of distance ``t + K - T - k``, where it is >= 0 (the rest is another row's, and masked).

    Transformer-XL's shift: pad a column, read the rows one step off. Only views and one pad, so its
    backward is one copy, where gathering each key's distance would scatter.
    """
    *lead, seg_len, n_keys = scores.shape
    padded = F.pad(scores, (1, 0)).view(*lead, n_keys + 1, seg_len)
    return padded[..., 1:, :].reshape(*lead, seg_len, n_keys)


class GTrXLBlock(nn.Module):
    """
    One GTrXL layer with identity-map reordering: ``x = g1(x, relu(attn(LN(x))))``, then
    ``x = g2(x, relu(mlp(LN(x))))``. LayerNorm only sits on the sublayer branches, so the gated
    path from input to output stays un-normalised.

    :param d_model: Width of the residual stream.
    :param n_heads: Number of attention heads.
    :param head_dim: Width of each head.
    :param mlp_dim: Hidden width of the position-wise MLP.
    :param gate_bias: Update-gate bias of both gates.
    """

    def __init__(self, d_model: int, n_heads: int, head_dim: int, mlp_dim: int, gate_bias: float) -> None:
        super().__init__()
        self.n_heads = n_heads
        self.head_dim = head_dim
        self.scale = head_dim**-0.5
        inner = n_heads * head_dim
        self.attn_norm = nn.LayerNorm(d_model)
        self.q_proj = nn.Linear(d_model, inner, bias=False)
        self.kv_proj = nn.Linear(d_model, 2 * inner, bias=False)
        self.r_proj = nn.Linear(d_model, inner, bias=False)
        # Transformer-XL's global content (u) and position (v) biases, replacing the query term
        # of the absolute-position attention for keys and relative positions respectively.
        self.u = nn.Parameter(th.zeros(n_heads, head_dim))
        self.v = nn.Parameter(th.zeros(n_heads, head_dim))
        self.out_proj = nn.Linear(inner, d_model)
        self.attn_gate = GRUGate(d_model, gate_bias)
        self.mlp_norm = nn.LayerNorm(d_model)
        self.mlp = nn.Sequential(nn.Linear(d_model, mlp_dim), nn.ReLU(), nn.Linear(mlp_dim, d_model))
        self.mlp_gate = GRUGate(d_model, gate_bias)

    def forward(self, x: th.Tensor, memory: th.Tensor, pos_emb: th.Tensor, mask: th.Tensor) -> th.Tensor:
        """
        :param x: Segment inputs ``[T, B, d_model]``.
        :param memory: Memory of this layer ``[M, B, d_model]``.
        :param pos_emb: Sinusoid embedding of the distances ``M+T-1 .. 0``, longest first, ``[M+T, d_model]``.
        :param mask: True where query ``t`` may attend to key ``k``, ``[B, 1, T, M+T]``.
        :return: Layer output ``[T, B, d_model]``.
        """
        seg_len, batch_size, _ = x.shape
        normed = self.attn_norm(th.cat((memory, x), dim=0))
        q = self.q_proj(normed[memory.shape[0] :]).view(seg_len, batch_size, self.n_heads, self.head_dim)
        k, v = self.kv_proj(normed).view(-1, batch_size, 2 * self.n_heads, self.head_dim).chunk(2, dim=2)
        r = self.r_proj(pos_emb).view(-1, self.n_heads, self.head_dim)

        content = th.einsum("tbhd,kbhd->bhtk", q + self.u, k)
        # Score of every query against every distance, then each key's distance: a shift of each row
        position = relative_shift(th.einsum("tbhd,jhd->bhtj", q + self.v, r))
        scores = ((content + position) * self.scale).masked_fill(~mask, float("-inf"))
        attn = th.einsum("bhtk,kbhd->tbhd", scores.softmax(dim=-1), v)

        y = self.out_proj(attn.reshape(seg_len, batch_size, -1))
        x = self.attn_gate(x, th.relu(y))
        return self.mlp_gate(x, th.relu(self.mlp(self.mlp_norm(x))))


class GTrXL(nn.Module):
    """
    Gated Transformer-XL over a time-major segment, with a per-layer memory of past hidden states.

    One call processes a whole ``T``-step segment at once; calling it on consecutive segments with the
    returned memory gives the same outputs as one call on their concatenation as long as no query
    needs a key more than ``mem_len`` steps in the past. That holds for every query with
    ``sliding_window``; without it (Transformer-XL's own attention) a segment's step ``t`` sees up to
    ``mem_len + t`` keys, so a model trained on segments is another function when it acts one step at a
    time (``experiments/act_vs_sequence.py`` measures how far).

    :param input_dim: Size of the input features.
    :param d_model: Width of the residual stream and of the output.
    :param n_layers: Number of GTrXL layers.
    :param n_heads: Number of attention heads.
    :param head_dim: Width of each head.
    :param mem_len: Number of past hidden states kept per layer (0: attend within the segment only).
    :param gate_bias: Update-gate bias ``b_g``; positive values initialise each layer near the identity.
    :param mlp_dim: Hidden width of the position-wise MLP; defaults to ``d_model``, which keeps
        acting cheap (the attention, not the MLP, is what gives the model its memory).
    :param sliding_window: Let each query attend to the ``mem_len`` steps before it and itself only,
        in a segment as when acting, so training, the runner pass and acting compute one function.
    :param input_conv: Steps of embedded input each position reads before the first layer: a causal,
        depthwise convolution that stops at episode starts (1: none). It hands the first layer
        differences and averages of consecutive observations (a velocity from positions, a filtered
        noisy reading), which attention otherwise has to learn to form. Needs
        ``mem_len >= input_conv - 1``.
    """

    def __init__(
        self,
        input_dim: int,
        d_model: int = 256,
        n_layers: int = 2,
        n_heads: int = 8,
        head_dim: int = 32,
        mem_len: int = 64,
        gate_bias: float = 2.0,
        mlp_dim: int | None = None,
        sliding_window: bool = False,
        input_conv: int = 1,
    ) -> None:
        super().__init__()
        mlp_dim = d_model if mlp_dim is None else mlp_dim
        for name, value, minimum in (
            ("input_dim", input_dim, 1),
            ("d_model", d_model, 1),
            ("n_layers", n_layers, 1),
            ("n_heads", n_heads, 1),
            ("head_dim", head_dim, 1),
            ("mem_len", mem_len, 0),
            ("mlp_dim", mlp_dim, 1),
            ("input_conv", input_conv, 1),
        ):
            if value < minimum:
                raise ValueError(f"{name} must be >= {minimum}, got {value}")
        if input_conv - 1 > mem_len:
            raise ValueError(
                f"input_conv must be <= mem_len + 1 (the convolution reads its past from the memory), "
                f"got input_conv={input_conv} with mem_len={mem_len}"
            )
        self.input_dim = input_dim
        self.d_model = d_model
        self.n_layers = n_layers
        self.n_heads = n_heads
        self.mem_len = mem_len
        self.sliding_window = sliding_window
        self.input_proj = nn.Linear(input_dim, d_model)
        # Weight of the embedding j + 1 steps back, per channel; the current step's is 1. Random, as
        # nn.Conv1d's: at zero no channel would mix steps, and Adam would take thousands of steps to
        # form a difference, where random weights give the next layer a basis of them at once.
        self.conv_weight = None
        if input_conv > 1:
            bound = input_conv**-0.5
            self.conv_weight = nn.Parameter(th.empty(input_conv - 1, d_model).uniform_(-bound, bound))
        self.layers = nn.ModuleList(
            GTrXLBlock(d_model, n_heads, head_dim, mlp_dim, gate_bias) for _ in range(n_layers)
        )
        # Derived from the constructor arguments, so kept out of the state dict.
        inv_freq = 1.0 / (10000.0 ** (th.arange(0, d_model, 2, dtype=th.float32) / d_model))
        self.register_buffer("inv_freq", inv_freq, persistent=False)

    def initial_memory(self, batch_size: int, device: th.device | str | None = None) -> GTrXLMemory:
        """Empty memory: every slot invalid, so nothing before the first step can be attended to."""
        weight = self.input_proj.weight
        device = weight.device if device is None else device
        return GTrXLMemory(
            states=th.zeros(
                self._n_slots, self.mem_len, batch_size, self.d_model, dtype=weight.dtype, device=device
            ),
            valid=th.zeros(self.mem_len, batch_size, dtype=th.bool, device=device),
        )

    @property
    def _n_slots(self) -> int:
        return self.n_layers + (self.conv_weight is not None)

    def _convolve(self, embedded: th.Tensor, past: th.Tensor, ids: th.Tensor) -> th.Tensor:
        """``embedded [T, B, D]`` plus each step's weighted predecessors in ``cat(past, embedded)``
        that share its episode id (``ids``, ``[M + T, B]``)."""
        seg_len, mem_slots = embedded.shape[0], past.shape[0]
        history = th.cat((past, embedded), dim=0)
        query_ids = ids[mem_slots:]
        out = embedded
        for lag, weight in enumerate(self.conv_weight, start=1):
            shifted = slice(mem_slots - lag, mem_slots - lag + seg_len)
            same = (ids[shifted] == query_ids).unsqueeze(-1)
            out = out + weight * (history[shifted] * same)
        return out

    def forward(
        self, x: th.Tensor, memory: GTrXLMemory, episode_starts: th.Tensor
    ) -> tuple[th.Tensor, GTrXLMemory]:
        """
        :param x: Inputs ``[T, B, input_dim]``, ``T >= 1``.
        :param memory: Memory from :meth:`initial_memory` or from the previous call.
        :param episode_starts: ``[T, B]``, non-zero where the step is the first of a new episode.
        :return: Outputs ``[T, B, d_model]`` and the memory to pass to the next call.
        """
        seg_len = x.shape[0]
        mem_slots = memory.states.shape[1]
        n_keys = mem_slots + seg_len
        device = x.device

        # Episode ids: segment steps count the starts so far; valid memory is episode 0, invalid
        # memory -1, which no query has. A query may attend to a key iff both share an id and the
        # key is not in its future; the diagonal always qualifies, so no row is fully masked.
        query_ids = th.cumsum((episode_starts != 0).to(th.long), dim=0)
        key_ids = th.cat((memory.valid.to(th.long) - 1, query_ids), dim=0)
        distance = (th.arange(seg_len, device=device) + mem_slots)[:, None] - th.arange(n_keys, device=device)
        in_reach = (distance >= 0) & (distance <= self.mem_len) if self.sliding_window else distance >= 0
        mask = (query_ids.T[:, :, None] == key_ids.T[:, None, :]) & in_reach
        distances = th.arange(n_keys - 1, -1, -1, device=device, dtype=self.inv_freq.dtype)  # longest first
        phase = distances[:, None] * self.inv_freq
        pos_emb = th.cat((phase.sin(), phase.cos()), dim=-1)[:, : self.d_model]

        hidden = self.input_proj(x)
        layer_inputs = []
        layer_memories = memory.states
        if self.conv_weight is not None:
            layer_inputs.append(hidden)
            hidden = self._convolve(hidden, memory.states[0], key_ids)
            layer_memories = memory.states[1:]
        for layer, layer_memory in zip(self.layers, layer_memories, strict=True):
            layer_inputs.append(hidden)
            hidden = layer(hidden, layer_memory, pos_emb, mask[:, None])

        keep = slice(max(n_keys - self.mem_len, 0), n_keys)
        states = th.cat((memory.states, th.stack(layer_inputs)), dim=1)[:, keep].detach()
        valid = (key_ids == query_ids[-1])[keep]
        return hidden, GTrXLMemory(states, valid)
