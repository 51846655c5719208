"""Does ``torch.compile`` pay for the learner on CPU? Seconds to compile; ms per learner step, both ways.

    python experiments/learner_compile.py [--env CartPoleNoVel-v1] [--what loss] [--threads 1] \\
        [--steps 40] [--rounds 9] [--out experiments/results/learner/compile_loss.jsonl]

The model is the env's ALD CPU entry (``from_preset("cpu", env)``) with one prepared batch (one rollout
through the runner); a learner step is ``model.objective.step`` (loss, backward, the guard, Adam). ``--what
forward`` compiles the GTrXL's forward (and so its backward); ``--what loss`` the objective's whole loss (the
forward, V-trace, V-MPO and the value loss: one graph, its ``.item()`` logging captured as outputs), so that
only the guard and Adam stay eager. Inductor needs a C++ compiler. The eager and the compiled step alternate
in every round on the same model and batch, in rotating order; the result is their medians, and the
compiled step's matrix products under the profiler (what fusing the rest cannot remove).
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from datetime import date
from pathlib import Path

import torch as th
import torch._dynamo

from sb3_ald import ALD
from sb3_ald.paper_envs import machine


def matmul_ms_per_step(objective, batch, rate: float, steps: int) -> float:
    """The compiled step's matrix products (self time of mm, bmm, addmm under the profiler), in ms per step:
    the floor that fusing the other ops leaves."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as profiler:
        for _ in range(steps):
            objective.step(batch, rate)
    matmuls = ("aten::mm", "aten::bmm", "aten::addmm")
    total_us = sum(event.self_cpu_time_total for event in profiler.key_averages() if event.key in matmuls)
    return total_us / 1e3 / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="CartPoleNoVel-v1")
    parser.add_argument("--what", choices=("forward", "loss"), default="loss")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=9)
    parser.add_argument("--out", type=Path, default=Path("experiments/results/learner/compile_loss.jsonl"))
    args = parser.parse_args()
    th.set_num_threads(args.threads)
    th.manual_seed(0)
    model = ALD.from_preset(
        "cpu", args.env, seed=0, async_learner=False, actors="vecenv", n_distill_workers=1
    )
    batches: list = []
    model.runner.sinks.append(batches.append)
    model.learn(model.n_envs * model.n_steps)
    batch, objective = batches[-1], model.objective
    rate = float(model.learning_rate) if isinstance(model.learning_rate, float | int) else 1e-3
    gtrxl = model.learner_model.gtrxl
    # each side's callable and the attribute it takes: the GTrXL's forward, or the objective's loss
    owner, name = (gtrxl, "forward") if args.what == "forward" else (objective, "loss")
    eager = getattr(owner, name)
    torch._dynamo.config.capture_scalar_outputs = True  # the loss's .item() logging stays in the graph
    compiled = th.compile(eager, dynamic=False)

    def ms_per_step(side) -> float:
        setattr(owner, name, side)
        began = time.perf_counter()
        for _ in range(args.steps):
            objective.step(batch, rate)
        return (time.perf_counter() - began) / args.steps * 1e3

    ms_per_step(eager)  # warm-up
    began = time.perf_counter()
    setattr(owner, name, compiled)
    objective.step(batch, rate)  # the first call compiles
    compile_s = time.perf_counter() - began
    explained = torch._dynamo.explain(eager)(batch) if args.what == "loss" else None
    runs: dict[str, list[float]] = {"eager": [], "compiled": []}
    for round_ in range(args.rounds):
        for side in ("eager", "compiled") if round_ % 2 else ("compiled", "eager"):
            runs[side].append(ms_per_step(eager if side == "eager" else compiled))
    eager_ms, compiled_ms = (statistics.median(runs[side]) for side in ("eager", "compiled"))
    matmul_ms = matmul_ms_per_step(objective, batch, rate, args.steps)
    record = {
        "env": args.env,
        "compiled": args.what,
        "torch_threads": args.threads,
        "eager_ms_per_step": round(eager_ms, 3),
        "compiled_ms_per_step": round(compiled_ms, 3),
        "speedup": round(eager_ms / compiled_ms, 3),
        "graphs": explained.graph_count if explained else None,
        "graph_breaks": explained.graph_break_count if explained else None,
        "compiled_matmul_ms_per_step": round(matmul_ms, 3),
        "compile_s": round(compile_s, 1),
        # None: the compiled step is no faster, so the compile never repays
        "steps_to_repay_compile": (
            round(compile_s * 1e3 / (eager_ms - compiled_ms)) if compiled_ms < eager_ms else None
        ),
        "rounds": runs,
        "machine": machine(),
        "date": date.today().isoformat(),
        "torch": th.__version__,
    }
    print(json.dumps(record, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with args.out.open("a") as out:
        out.write(json.dumps(record) + "\n")


if __name__ == "__main__":
    main()
