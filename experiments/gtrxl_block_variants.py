"""Fewer small ops per GTrXL layer, measured: forward + backward of the CartPoleNoVel-v1 entry's GTrXL.

    python experiments/gtrxl_block_variants.py [--rounds 3] [--out FILE]

The entry's learner (d 128, 1 layer, 4 heads x 32, memory 32) on a batch of its shape (21 x 8 steps), one
torch thread. Each variant keeps the state dict and agrees with the layer as it is to float tolerance
(the largest relative difference of the output and every gradient is reported):

- ``as is``: :class:`sb3_ald.gtrxl.GTrXLBlock`;
- ``gates``: each GRU gate's r and z in one add and one sigmoid, and ``lerp`` for ``x + z (h - x)``;
- ``gates + layout``: also the heads laid out ``[B, H, T, D]`` once, for plain batched matmuls in place of
  the einsums' own copies;
- ``gates + sdpa``: also torch's ``scaled_dot_product_attention``, with the relative-position scores as
  its additive mask.

It also reports the layer's matmul FLOPs (``FlopCounterMode``) against the best dense matmul rate here, to
show how much of the layer's time is arithmetic.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import torch as th
import torch.nn.functional as F

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sb3_ald.bench.learner import matmul_flops_per_second
from sb3_ald.gtrxl import GRUGate, GTrXL, GTrXLBlock, relative_shift


def _gate_fused(self: GRUGate, x: th.Tensor, y: th.Tensor) -> th.Tensor:
    wy, dim = self.w(y), x.shape[-1]
    bias = th.cat((th.zeros(dim), th.full((dim,), self.gate_bias)))
    r, z = th.sigmoid(wy[..., : 2 * dim] + self.u_rz(x) - bias).chunk(2, dim=-1)
    h = th.tanh(wy[..., 2 * dim :] + self.u_g(r * x))
    return th.lerp(x, h, z)


def _heads(self: GTrXLBlock, x: th.Tensor, memory: th.Tensor, pos_emb: th.Tensor):
    seg_len, batch_size, _ = x.shape
    heads, width = self.n_heads, self.head_dim
    normed = self.attn_norm(th.cat((memory, x), dim=0))
    q = self.q_proj(normed[memory.shape[0] :]).view(seg_len, batch_size, heads, width).permute(1, 2, 0, 3)
    k, v = self.kv_proj(normed).view(-1, batch_size, 2, heads, width).permute(2, 1, 3, 0, 4)
    r = self.r_proj(pos_emb).view(-1, heads, width).permute(1, 2, 0)
    return q, k, v, r


def _finish(self: GTrXLBlock, x: th.Tensor, attn: th.Tensor) -> th.Tensor:
    seg_len, batch_size, _ = x.shape
    y = self.out_proj(attn.permute(2, 0, 1, 3).reshape(seg_len, batch_size, -1))
    x = self.attn_gate(x, th.relu(y))
    return self.mlp_gate(x, th.relu(self.mlp(self.mlp_norm(x))))


def _block_layout(self: GTrXLBlock, x, memory, pos_emb, mask):
    q, k, v, r = _heads(self, x, memory, pos_emb)
    content = (q + self.u[:, None]) @ k.transpose(-1, -2)
    position = relative_shift((q + self.v[:, None]) @ r)
    scores = ((content + position) * self.scale).masked_fill(~mask, float("-inf"))
    return _finish(self, x, scores.softmax(dim=-1) @ v)


def _block_sdpa(self: GTrXLBlock, x, memory, pos_emb, mask):
    q, k, v, r = _heads(self, x, memory, pos_emb)
    bias = (relative_shift((q + self.v[:, None]) @ r) * self.scale).masked_fill(~mask, float("-inf"))
    attn = F.scaled_dot_product_attention(q + self.u[:, None], k, v, attn_mask=bias, scale=self.scale)
    return _finish(self, x, attn)


VARIANTS = {
    "as is": (GRUGate.forward, GTrXLBlock.forward),
    "gates": (_gate_fused, GTrXLBlock.forward),
    "gates + layout": (_gate_fused, _block_layout),
    "gates + sdpa": (_gate_fused, _block_sdpa),
}


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--calls", type=int, default=200, help="forward + backward calls per round")
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    th.set_num_threads(1)
    th.manual_seed(0)
    model = GTrXL(4, d_model=128, n_layers=1, n_heads=4, head_dim=32, mem_len=32)
    for param in model.parameters():
        param.data.normal_(0.0, 0.1)
    x, starts = th.randn(21, 8, 4), (th.rand(21, 8) < 0.05).float()
    memory = model.initial_memory(8)
    memory = memory._replace(states=th.randn_like(memory.states), valid=th.rand(32, 8) < 0.8)

    def step() -> list[th.Tensor]:
        out, _ = model(x, memory, starts)
        model.zero_grad(set_to_none=True)
        (out**2).sum().backward()
        return [out.detach(), *(p.grad.clone() for p in model.parameters())]

    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        step()
    flops, rate = counter.get_total_flops(), matmul_flops_per_second()
    reference = step()
    times: dict[str, list[float]] = {name: [] for name in VARIANTS}
    errors = {}
    for round_ in range(args.rounds):
        order = list(VARIANTS)[round_ % len(VARIANTS) :] + list(VARIANTS)[: round_ % len(VARIANTS)]
        for name in order:
            GRUGate.forward, GTrXLBlock.forward = VARIANTS[name]
            got = step()
            errors[name] = max(
                ((a - b).abs().max() / b.abs().max().clamp_min(1e-12)).item()
                for a, b in zip(got, reference, strict=True)
            )
            for _ in range(20):
                step()
            began = time.perf_counter()
            for _ in range(args.calls):
                step()
            times[name].append((time.perf_counter() - began) / args.calls * 1e3)
    GRUGate.forward, GTrXLBlock.forward = VARIANTS["as is"]
    medians = {name: statistics.median(ms) for name, ms in times.items()}
    limit_ms = flops / rate * 1e3
    print(f"forward + backward: {flops / 1e6:.0f} MFLOP, {limit_ms:.2f} ms at {rate / 1e9:.1f} GFLOP/s")
    for name, ms in medians.items():
        share = limit_ms / ms
        print(
            f"  {name:16s} {ms:6.2f} ms ({medians['as is'] / ms:.2f}x, {share:.0%} of the limit), "
            f"max rel diff {errors[name]:.1e}"
        )
    if args.out:
        from sb3_ald.paper_envs import machine

        record = {"command": " ".join(sys.argv), "machine": machine(), "mflop": flops / 1e6}
        record.update(
            {"matmul_gflops": rate / 1e9, "ms": times, "median_ms": medians, "max_rel_diff": errors}
        )
        args.out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
