"""What a second worker beside the learner costs its update: the interpreter lock, or the machine.

    python experiments/learner_contention.py [--env popgym-RepeatPreviousEasy-v0] [--repeats 60] [--rounds 5]

ALD on two cores runs its learner's update beside distillation (a thread) and acting. This times one learner
update (``bench learner``'s, the env's CPU entry, one torch thread) alone, and beside a second worker that
loops either the same kind of update (many small ops, each holding the interpreter lock while Python
dispatches it) or one large matmul (which releases it), the worker a thread of this process or a process of
its own. A thread that slows the update more than a process does costs it the lock; what a process costs is
the machine's (caches, memory, the other core). Medians of the rounds; the result goes to
experiments/results/learner/contention_ENV.json.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import threading
from datetime import date
from pathlib import Path
from typing import Any

import torch as th

from sb3_ald.bench import learner
from sb3_ald.paper_envs import machine
from sb3_ald.registry import register_envs


def prepared(env_id: str) -> learner.PreparedLearner:
    register_envs(env_id)
    learner.SIZES[env_id] = ("cpu", env_id, {})
    return learner.PreparedLearner(env_id)


def loop_updates(env_id: str, stop: Any, ready: Any) -> None:
    th.set_num_threads(1)
    size = prepared(env_id)
    size.update()
    ready.set()
    while not stop.is_set():
        size.update()


def loop_matmul(env_id: str, stop: Any, ready: Any) -> None:
    th.set_num_threads(1)
    a = th.randn(512, 512)
    ready.set()
    while not stop.is_set():
        a @ a


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="popgym-RepeatPreviousEasy-v0")
    parser.add_argument("--repeats", type=int, default=60)
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--out", type=Path, help="default: experiments/results/learner/contention_ENV.json")
    args = parser.parse_args()
    out = args.out or Path(f"experiments/results/learner/contention_{args.env}.json")
    th.set_num_threads(1)
    size = prepared(args.env)
    for _ in range(5):  # warm up
        size.update()

    def ms() -> float:
        return learner.median_ms(size.update, args.repeats // args.rounds, args.rounds)

    record: dict[str, Any] = {"env": args.env, "ms_alone": round(ms(), 2)}
    for work, target in (("updates", loop_updates), ("matmul", loop_matmul)):
        for kind in ("thread", "process"):
            if kind == "thread":
                stop, ready = threading.Event(), threading.Event()
                worker: Any = threading.Thread(target=target, args=(args.env, stop, ready), daemon=True)
            else:
                context = mp.get_context("spawn")
                stop, ready = context.Event(), context.Event()
                worker = context.Process(target=target, args=(args.env, stop, ready), daemon=True)
            worker.start()
            if not ready.wait(300):
                raise RuntimeError(f"the {kind} looping {work} did not start within 300 s")
            record[f"ms_beside_a_{kind}_of_{work}"] = round(ms(), 2)
            stop.set()
            worker.join(60)
    record["ms_alone_again"] = round(ms(), 2)
    record.update(
        repeats=args.repeats,
        rounds=args.rounds,
        machine=machine(),
        date=date.today().isoformat(),
        torch=th.__version__,
    )
    print(json.dumps(record, indent=1))
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
