"""Does ``torch.compile`` pay for the learner on CPU? Seconds to compile; ms per learner step, both ways.

    python experiments/learner_compile.py [--env CartPoleNoVel-v1] [--steps 40] [--rounds 5]

The model is the env's ALD CPU entry (``from_preset("cpu", env)``) with one prepared batch (one rollout
through the runner); a learner step is ``model.objective.step`` (loss, backward, the guard, Adam). The GTrXL's
forward is compiled (inductor, which needs a C++ compiler), the rest of the step stays eager: the loss and the
optimizer are many Python-level pieces with ``.item()`` logging that would break the graph anyway. Medians of
the rounds, one torch thread; the result goes to experiments/results/learner/compile.json.
"""

from __future__ import annotations

import argparse
import json
import time
from datetime import date
from pathlib import Path

import torch as th

from sb3_ald import ALD
from sb3_ald.bench.learner import median_ms
from sb3_ald.paper_envs import machine


def ms_per_step(model: ALD, batch, steps: int, rounds: int) -> float:
    rate = float(model.learning_rate) if isinstance(model.learning_rate, float | int) else 1e-3
    return median_ms(lambda: model.objective.step(batch, rate), steps, rounds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="CartPoleNoVel-v1")
    parser.add_argument("--steps", type=int, default=40)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", type=Path, default=Path("experiments/results/learner/compile.json"))
    args = parser.parse_args()
    th.set_num_threads(1)
    model = ALD.from_preset("cpu", args.env, seed=0, async_learner=False)
    batches: list = []
    model.runner.sinks.append(batches.append)
    model.learn(model.n_envs * model.n_steps)
    batch = batches[-1]
    eager = ms_per_step(model, batch, args.steps, args.rounds)
    gtrxl = model.learner_model.gtrxl
    gtrxl.forward = th.compile(gtrxl.forward)
    began = time.perf_counter()
    model.objective.step(batch, 1e-3)  # the first call compiles
    compile_s = time.perf_counter() - began
    compiled = ms_per_step(model, batch, args.steps, args.rounds)
    record = {
        "env": args.env,
        "eager_ms_per_step": eager,
        "compiled_ms_per_step": compiled,
        "compile_s": compile_s,
        "steps_to_repay_compile": compile_s * 1e3 / max(eager - compiled, 1e-9),
        "machine": machine(),
        "date": date.today().isoformat(),
        "torch": th.__version__,
    }
    print(json.dumps(record, indent=1))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
