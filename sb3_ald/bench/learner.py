"""Learner updates per second against the machine's limit, and against older code: ``bench learner``.

    python -m sb3_ald.bench learner [--sizes entry paper-2 paper-4] [--against GIT_REF] \\
        [--seconds 2] [--rounds 5] [--out experiments/results/learner]

One learner update is what the objective does per gradient step: the loss (the forward pass over a
prepared batch, V-trace, V-MPO's or PPO's terms), the backward pass, clipping, the non-finite guard and
the optimizer step (``model.objective.step``). Each size is a preset's ALD model with a real batch: one
rollout of its envs through the runner. The runner pass (``model.runner.prepare``) is timed beside it.

The limit is the update's forward + backward FLOPs (torch's ``FlopCounterMode``: the matrix products)
at the rate a dense square matmul reaches on the same machine and threads; the share of it that an
update reaches says how much of its time is the arithmetic and how much the rest (small ops, Python).

``--against REF`` measures the code at that git ref too, in the same run: each code runs in its own
worker process (the other waits), the two alternate in rotating order in every round, and the report
gives the medians and their ratio. The workers import the package of their own tree; this file is the
measuring side, so it only calls what both have.
"""

from __future__ import annotations

import io
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from collections.abc import Callable
from contextlib import ExitStack
from pathlib import Path
from typing import Any

#: size -> (preset, env id, overrides): the public entry's learner and the paper's two GTrXLs
SIZES: dict[str, tuple[str, str, dict[str, Any]]] = {
    "entry": ("cpu", "CartPoleNoVel-v1", {}),
    "paper-2": ("paper", "IMaze-9-v0", {"n_envs": 64}),
    "paper-4": ("paper", "IMaze-15-v0", {"n_envs": 64}),
}
DESCRIPTIONS = {
    "entry": "CartPoleNoVel-v1's CPU entry (GTrXL d 128, 1 layer; 8 x 20 steps, V-MPO)",
    "paper-2": "the paper's I-Maze 9 (GTrXL d 256, 2 layers; 64 x 20 steps, V-MPO)",
    "paper-4": "the paper's I-Maze 15 (GTrXL d 256, 4 layers; 64 x 20 steps, V-MPO)",
}
ROOT = Path(__file__).resolve().parents[2]


# --- the measuring side: runs in a worker, against whichever sb3_ald its tree has ---------------------


class PreparedLearner:
    """A preset's ALD model inline with one prepared batch, and what its update and runner pass cost."""

    def __init__(self, name: str) -> None:
        import torch as th

        from sb3_ald import ALD

        preset, env_id, overrides = SIZES[name]
        th.manual_seed(0)
        self.model = ALD.from_preset(
            preset, env_id, seed=0, async_learner=False, actors="vecenv", n_distill_workers=1, **overrides
        )
        batches: list[Any] = []
        self.model.runner.sinks.append(batches.append)
        self.model.learn(self.model.n_envs * self.model.n_steps)  # one rollout, through the runner
        self.model.runner.sinks.remove(batches.append)
        self.batch = batches[-1]
        self.samples = self.batch.rewards.numel()
        rate = self.model.learning_rate
        self.learning_rate = float(rate if isinstance(rate, float | int) else rate(1.0))

    def update(self) -> None:
        self.model.objective.step(self.batch, self.learning_rate)

    def runner(self) -> None:
        self.model.runner.prepare(self.batch)

    def flops(self) -> dict[str, int]:
        from torch.utils.flop_counter import FlopCounterMode

        counts = {}
        for kind, work in (("update", self.update), ("runner", self.runner)):
            with FlopCounterMode(display=False) as counter:
                work()
            counts[kind] = int(counter.get_total_flops())
        return counts


def median_ms(work: Callable[[], object], repeats: int, rounds: int) -> float:
    """The median over ``rounds`` of the mean milliseconds of ``repeats`` calls of ``work`` (no warm-up: the
    caller decides what the first call may cost)."""
    runs = []
    for _ in range(rounds):
        began = time.perf_counter()
        for _ in range(repeats):
            work()
        runs.append((time.perf_counter() - began) / repeats * 1e3)
    return statistics.median(runs)


def _rate(work: Any, seconds: float, least: int = 5) -> float:
    """Calls of ``work`` per second over about ``seconds``, and over ``least`` calls at least (a paper-sized
    update takes about a second), after one warm-up call."""
    work()
    calls, began = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - began) < seconds or calls < least:
        work()
        calls += 1
    return calls / elapsed


def matmul_flops_per_second(seconds: float = 1.0) -> float:
    """The best rate of dense float32 square matmuls (256, 512, 1024) at torch's current threads."""
    import torch as th

    best = 0.0
    for n in (256, 512, 1024):
        a, b = th.randn(n, n), th.randn(n, n)
        best = max(best, _rate(lambda a=a, b=b: a @ b, seconds / 3) * 2 * n**3)
    return best


def _worker(threads: int) -> None:
    """Answer one JSON line per command line: ``build SIZE``, ``time SIZE SECONDS`` or ``matmul``."""
    import torch as th

    import sb3_ald

    th.set_num_threads(threads)
    sizes: dict[str, PreparedLearner] = {}
    print(json.dumps({"package": str(Path(sb3_ald.__file__).resolve().parent)}), flush=True)
    for line in sys.stdin:
        command, *args = line.split()
        if command == "build":
            sizes[args[0]] = size = PreparedLearner(args[0])
            reply: dict[str, Any] = {"samples": size.samples, "flops": size.flops()}
        elif command == "time":
            size, seconds = sizes[args[0]], float(args[1])
            reply = {"update": _rate(size.update, seconds), "runner": _rate(size.runner, seconds)}
        else:
            reply = {"matmul": matmul_flops_per_second()}
        print(json.dumps(reply), flush=True)


# --- the driving side ----------------------------------------------------------------------------------


class _Worker:
    """A worker process on the package of ``tree``, driven one command at a time."""

    def __init__(self, tree: Path, threads: int) -> None:
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tree), os.environ.get("PYTHONPATH", "")])}
        run = "import runpy, sys; sys.argv = sys.argv[1:]; runpy.run_path(sys.argv[0], run_name='__main__')"
        self.process = subprocess.Popen(
            [sys.executable, "-c", run, __file__, "--worker", str(threads)],
            cwd=tree,
            env=env,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        package = Path(self.read()["package"])
        if package.parent != tree.resolve():
            self.close()
            raise RuntimeError(f"the worker for {tree} imported sb3_ald from {package}, not from that tree")

    def read(self) -> dict[str, Any]:
        assert self.process.stdout is not None
        line = self.process.stdout.readline()
        if not line:
            code = self.process.wait()
            raise RuntimeError(f"a learner bench worker exited with {code} (its error is above)")
        return json.loads(line)

    def ask(self, command: str) -> dict[str, Any]:
        assert self.process.stdin is not None
        self.process.stdin.write(command + "\n")
        self.process.stdin.flush()
        return self.read()

    def close(self) -> None:
        if self.process.stdin is not None:
            self.process.stdin.close()
        self.process.wait(timeout=60)


def checkout(ref: str, into: Path) -> Path:
    """The tree of git ref ``ref`` of this repository, extracted under ``into``."""
    try:
        archive = subprocess.run(
            ["git", "-C", str(ROOT), "archive", "--format=tar", ref], check=True, capture_output=True
        ).stdout
    except (OSError, subprocess.CalledProcessError) as error:
        detail = getattr(error, "stderr", b"") or b""
        why = detail.decode().strip()
        raise ValueError(f"--against needs a git ref of {ROOT}, got {ref!r}: {why}") from error
    with tarfile.open(fileobj=io.BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    return into


def bench_learner(
    sizes: list[str], seconds: float, rounds: int, against: str | None = None, threads: int = 1
) -> dict[str, Any]:
    """Median learner updates/s and runner passes/s per size and code, their ratio, and the limit."""
    for size in sizes:
        if size not in SIZES:
            raise ValueError(f"sizes must be of {', '.join(SIZES)}, got {size!r}")
    with ExitStack() as stack:
        trees = {"this code": ROOT}
        if against is not None:
            folder = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sb3-ald-bench-")))
            trees[against] = checkout(against, folder)
        workers = {}
        for code, tree in trees.items():
            workers[code] = worker = _Worker(tree, threads)
            stack.callback(worker.close)
        built = {code: {size: w.ask(f"build {size}") for size in sizes} for code, w in workers.items()}
        matmul = workers["this code"].ask("matmul")["matmul"]
        runs: dict[str, dict[str, dict[str, list[float]]]] = {
            code: {size: {"update": [], "runner": []} for size in sizes} for code in trees
        }
        codes = list(trees)
        for round_ in range(rounds):
            for size in sizes:
                for code in codes[round_ % len(codes) :] + codes[: round_ % len(codes)]:
                    timed = workers[code].ask(f"time {size} {seconds}")
                    for kind, rate in timed.items():
                        runs[code][size][kind].append(rate)
    medians = {
        f"{size}, {code}: learner {kind}": statistics.median(rates) * built[code][size]["samples"]
        for code in runs
        for size in sizes
        for kind, rates in runs[code][size].items()
    }
    figures = {"matmul_flops_per_s": matmul, "threads": threads, "built": built, "runs": runs}
    return {"median_sps": medians, **figures}


def table(result: dict[str, Any]) -> str:
    """The Markdown table of a :func:`bench_learner` result, with the ratios and what each size is."""
    lines = [
        "| size | code | updates/s | samples/s | runner passes/s | update GFLOP | limit updates/s "
        "| of limit |",
        "|---|---|---|---|---|---|---|---|",
    ]
    ratios = []
    codes = list(result["runs"])
    for size in next(iter(result["runs"].values())):
        for code in codes:
            built, runs = result["built"][code][size], result["runs"][code][size]
            updates, runner = statistics.median(runs["update"]), statistics.median(runs["runner"])
            flops = built["flops"]["update"]
            limit = result["matmul_flops_per_s"] / flops
            lines.append(
                f"| {size} | {code} | {updates:.3g} | {updates * built['samples']:,.0f} | {runner:.3g} | "
                f"{flops / 1e9:.3g} | {limit:.3g} | {updates / limit:.0%} |"
            )
        if len(codes) == 2:
            new, old = (result["runs"][code][size] for code in codes)
            updates = statistics.median(new["update"]) / statistics.median(old["update"])
            passes = statistics.median(new["runner"]) / statistics.median(old["runner"])
            pair = f"{codes[0]} / {codes[1]}"
            ratios.append(f"- {size}: updates {updates:.2f}x, runner passes {passes:.2f}x ({pair})")
    sizes = [f"- {size}: {text}" for size, text in DESCRIPTIONS.items() if size in result["built"][codes[0]]]
    limit = (
        f"Limit: the update's FLOPs at {result['matmul_flops_per_s'] / 1e9:.1f} GFLOP/s, the best rate of a "
        f"dense float32 matmul here at {result['threads']} torch thread(s). Medians of the rounds."
    )
    return "\n".join([*lines, "", *ratios, "", *sizes, "", limit])


if __name__ == "__main__" and sys.argv[1:2] == ["--worker"]:
    _worker(int(sys.argv[2]))
