"""`python -m sb3_ald.bench startup`: what constructing a model from an env id costs before it can learn.

Each option runs in a fresh interpreter (imports included, as a user's script pays them): seconds
from the interpreter's start to the first env step of ``ALD("LstmPolicy", env_id, ...)`` and the
proportional set size (PSS, shared pages split between the processes that map them) of the whole
process tree at that moment, with the process count.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
from pathlib import Path
from typing import Any

#: The ways of building the envs measured: ALD's arguments after the policy (Python source; ENV is the id).
OPTIONS = {
    "ALD(policy, env_id): the defaults": "ENV",
    "ALD(policy, env_id, n_envs=30): SubprocVecEnv, as ALD builds it": "ENV, n_envs=30",
    "30 SubprocVecEnv, SB3's forkserver (nothing preloaded)": (
        "make_vec_env(ENV, 30, vec_env_cls=SubprocVecEnv, vec_env_kwargs={'start_method': 'forkserver'})"
    ),
    "30 SubprocVecEnv, spawn": (
        "make_vec_env(ENV, 30, vec_env_cls=SubprocVecEnv, vec_env_kwargs={'start_method': 'spawn'})"
    ),
    "30 DummyVecEnv (in-process)": "ENV, n_envs=30, vec_env_cls=DummyVecEnv",
}

_CHILD = """
import time
began = time.perf_counter()
import json, os, sys
import numpy as np
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv
from sb3_ald import ALD

def pss_kb(pid):
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            return sum(int(line.split()[1]) for line in f if line.startswith("Pss:"))
    except OSError:
        return 0

def tree(pid):
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            kids = [int(k) for k in f.read().split()]
    except OSError:
        kids = []
    return [pid] + [p for k in kids for p in tree(k)]

if __name__ == "__main__":
    ENV = sys.argv[1]
    model = ALD("LstmPolicy", __ARGS__)
    env = model.get_env()
    env.reset()
    env.step(np.zeros(env.num_envs, dtype=np.int64))
    seconds = time.perf_counter() - began
    pids = tree(os.getpid())
    print(json.dumps({"seconds": seconds, "pss_mb": sum(map(pss_kb, pids)) / 1024, "processes": len(pids),
                      "n_envs": env.num_envs}))
    model.close()
"""


def measure(env_id: str, args: str, cwd: Path) -> dict[str, float]:
    script = cwd / "startup_child.py"  # a file, so spawned workers can re-import the main module
    script.write_text(_CHILD.replace("__ARGS__", args))
    done = subprocess.run(
        [sys.executable, str(script), env_id],
        capture_output=True,
        text=True,
        check=True,
        cwd=cwd,
        timeout=600,
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def bench_startup(env_id: str, rounds: int, scratch: Path) -> dict[str, Any]:
    """Medians over rounds that rotate the order of the options."""
    runs: dict[str, list[dict[str, float]]] = {name: [] for name in OPTIONS}
    names = list(OPTIONS)
    for r in range(rounds):
        for name in names[r % len(names) :] + names[: r % len(names)]:
            runs[name].append(measure(env_id, OPTIONS[name], scratch))
    return {
        "env": env_id,
        "options": OPTIONS,
        "median": {
            name: {key: statistics.median(m[key] for m in measured) for key in measured[0]}
            for name, measured in runs.items()
        },
        "runs": runs,
    }
