"""How a Ray actor pool's calls are shaped, against the env steps per second reaching the driver.

    python experiments/ray_call_shape.py [--actors 8] [--seconds 5] [--rounds 2] [--out FILE]

The pool (:mod:`sb3_ald.ray_pool`) asks each actor for ``TRAJECTORIES_PER_CALL`` (4) trajectories per call.
A Ray actor that dies loses the trajectories of the call it was running, so fewer per call would lose
fewer env steps. This measures the other side, in one run, alternating (``bench pool``'s LSTM actors at
batch 1 on a local one-node Ray cluster):

- ``4 per call``: the pool as it is;
- ``1 per call``: one trajectory per call, two calls in flight;
- ``4 streamed``: each call a Ray streaming generator that yields its 4 trajectories one at a time, so a
  dead actor would lose only the one it was stepping.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import sys
from pathlib import Path
from typing import Any

import torch as th

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import sb3_ald.ray_pool as ray_pool  # noqa: E402
from sb3_ald.actor import ActorFailure  # noqa: E402
from sb3_ald.bench.throughput import bench_pool  # noqa: E402


class _StreamedActor(ray_pool.RayActor):
    def stream(self, params: list[Any], version: int, count: int) -> Any:
        import ray

        if version != self.actor.version:
            self.actor.load(ray.get(params[0]), version)
        for _ in range(count):
            try:
                trajectory = self.actor.rollout()
            except Exception:
                yield self.actor.failure()
                with contextlib.suppress(Exception):
                    self.close()
                return
            yield trajectory


class _StreamedPool(ray_pool.RayActorPool):
    def _call(self, actor_id: int) -> None:
        method = self._handles[actor_id].stream.options(num_returns="streaming")
        calls = method.remote(self._params, self._version, ray_pool.TRAJECTORIES_PER_CALL)
        self._in_flight[calls] = (actor_id, self._incarnations[actor_id])

    def next(self, timeout: float) -> Any:
        import ray

        if self._ready:
            return self._ready.popleft()
        ready, _ = ray.wait(list(self._in_flight), num_returns=1, timeout=timeout)
        if not ready:
            return None
        actor_id, incarnation = self._in_flight[ready[0]]
        try:
            message = ray.get(next(ready[0]))
        except StopIteration:
            del self._in_flight[ready[0]]
            self._call(actor_id)
            return None
        except ray.exceptions.RayActorError as error:
            message = ActorFailure(actor_id, str(error), 0, incarnation)
        if isinstance(message, ActorFailure):
            del self._in_flight[ready[0]]
            self._failed(actor_id, message.error, message.lost_steps)
            return None
        return message


SHAPES = {
    "4 per call": (ray_pool.RayActor, ray_pool.RayActorPool, 4),
    "1 per call": (ray_pool.RayActor, ray_pool.RayActorPool, 1),
    "4 streamed": (_StreamedActor, _StreamedPool, 4),
}


def main() -> None:
    formatter = argparse.RawDescriptionHelpFormatter
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=formatter)
    parser.add_argument("--actors", type=int, default=8)
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    import ray

    th.set_num_threads(1)
    os.environ.setdefault("RAY_worker_niceness", "0")
    ray.init(address="local", include_dashboard=False, log_to_driver=False)
    runs: dict[str, list[float]] = {shape: [] for shape in SHAPES}
    try:
        for round_ in range(args.rounds):
            order = list(SHAPES)[round_ % len(SHAPES) :] + list(SHAPES)[: round_ % len(SHAPES)]
            for shape in order:
                ray_pool.RayActor, ray_pool.RayActorPool, ray_pool.TRAJECTORIES_PER_CALL = SHAPES[shape]
                pool = bench_pool("IMaze-9-v0", args.seconds, 1, args.actors)
                runs[shape].append(pool["runs_sps"]["ray"][0])
                print(f"{shape}: {runs[shape][-1]:,.0f} env steps/s", flush=True)
    finally:
        ray.shutdown()
    medians = {shape: statistics.median(rates) for shape, rates in runs.items()}
    for shape, sps in medians.items():
        print(f"{shape:12s} {sps:>10,.0f} env steps/s ({sps / medians['4 per call']:.2f}x)")
    if args.out:
        from sb3_ald.paper_envs import machine

        record = {"command": " ".join(sys.argv), "machine": machine(), "runs_sps": runs}
        record["median_sps"] = medians
        args.out.write_text(json.dumps(record, indent=2) + "\n")


if __name__ == "__main__":
    main()
