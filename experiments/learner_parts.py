"""Where one learner update's milliseconds go, and how many ops it runs: what bounds ``bench learner``.

    python experiments/learner_parts.py [--size entry] [--repeats 100] [--rounds 5]

The model and batch are ``bench learner``'s (the size's preset ALD model inline, one rollout through the
runner). One update (``model.objective.step``) is split into the loss (the forward pass over the batch,
V-trace, V-MPO's terms), the backward pass, and the rest (clipping, the non-finite guard, Adam); torch's
profiler counts its ops and the time the matrix products take (under the profiler, so a little more than
without it). ``bench learner`` gives the limit: the update's FLOPs at a dense matmul's rate.
Medians of the rounds, one torch thread; the result goes to experiments/results/learner/parts.json.
"""

from __future__ import annotations

import argparse
import json
from datetime import date
from pathlib import Path

import torch as th
from torch.profiler import profile

from sb3_ald.bench.learner import PreparedLearner, median_ms
from sb3_ald.paper_envs import machine

MATMULS = ("aten::mm", "aten::addmm", "aten::bmm")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", default="entry")
    parser.add_argument("--repeats", type=int, default=100)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("experiments/results/learner/parts.json"))
    args = parser.parse_args()
    th.set_num_threads(1)
    size = PreparedLearner(args.size)
    objective, batch = size.model.objective, size.batch

    def loss_and_backward() -> None:
        objective.model.optimizer.zero_grad(set_to_none=True)
        objective.loss(batch).loss.backward()

    for work in (size.update, loss_and_backward):  # warm up
        work()
    update = median_ms(size.update, args.repeats, args.rounds)
    loss = median_ms(lambda: objective.loss(batch), args.repeats, args.rounds)
    backward = median_ms(loss_and_backward, args.repeats, args.rounds) - loss
    with profile() as prof:
        for _ in range(10):
            size.update()
    events = prof.key_averages()
    ops = sum(event.count for event in events) / 10
    matmul_ms = sum(event.self_cpu_time_total for event in events if event.key in MATMULS) / 10 / 1e3
    record = {
        "size": args.size,
        "ms_per_update": round(update, 3),
        "ms_loss": round(loss, 3),
        "ms_backward": round(backward, 3),
        "ms_rest": round(update - loss - backward, 3),
        "ops_per_update": round(ops),
        "ms_matmuls_profiled": round(matmul_ms, 3),
        "repeats": args.repeats,
        "rounds": args.rounds,
        "machine": machine(),
        "date": date.today().isoformat(),
        "torch": th.__version__,
    }
    print(json.dumps(record, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
