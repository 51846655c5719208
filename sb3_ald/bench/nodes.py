"""Ray actors over several nodes against the same actors on one node: ``bench nodes``.

    python -m sb3_ald.bench nodes [--nodes 3] [--actors 6] [--seconds 10] [--rounds 3] [--out FILE]

One :class:`~sb3_ald.bench.cluster.LocalCluster` on this machine: a head without CPUs (the driver) and
``--nodes`` actor nodes, the first labelled. Each round starts a Ray actor pool (LSTM actors at batch 1, as
``bench pool``'s) twice, in rotating order: spread over every node (the pool's default), and with every
actor on the labelled node. It reports the env steps per second that reach the driver (median of the
rounds, from when every actor has sent a trajectory: a node starts as many workers ahead as it has CPUs,
so fewer nodes start their actors later), each pool's start-up, where its actors ran, and
what one parameter publish weighs: the bytes Ray moves to each node that hosts actors, once per version,
for the actor of each preset named.

Every node shares this machine's cores, so the figure compares what spreading costs (one raylet and
object store more per node, the trajectories' trip from more raylets), not more compute.
"""

from __future__ import annotations

import pickle
import statistics
from collections import Counter
from typing import Any

import gymnasium as gym

#: the actors whose publish is weighed: (preset, env id)
PUBLISHED = (("cpu", "IMaze-9-v0"), ("paper", "IMaze-9-v0"), ("paper", "MetaFetch-4-v0"))
_LABEL = "bench_one_node"


def publish_bytes(preset: str, env_id: str) -> dict[str, int]:
    """The parameters and the bytes (pickled, as Ray serialises numpy arrays) of one publish of the
    actor of ``preset``'s entry for ``env_id``."""
    from sb3_ald import ALD
    from sb3_ald.ray_pool import payload

    model = ALD.from_preset(preset, env_id, n_envs=1, seed=0)
    try:
        params = model.policy.state_dict()
        return {
            "parameters": sum(v.numel() for v in params.values()),
            "bytes": len(pickle.dumps(payload(params), protocol=5)),
        }
    finally:
        model.close()


def bench_nodes(env_id: str, seconds: float, rounds: int, n_actors: int, nodes: int) -> dict[str, Any]:
    """Env steps/s of ``n_actors`` Ray actors spread over ``nodes`` nodes and on one node, side by side."""
    if nodes < 2:
        raise ValueError(f"nodes must be >= 2 (one node is the comparison), got {nodes}")
    from sb3_ald.actor import ActorSpec
    from sb3_ald.bench.cluster import LocalCluster  # before Ray: it keeps the nodes on the loopback
    from sb3_ald.bench.throughput import pool_steps_per_second
    from sb3_ald.policies import LstmPolicy
    from sb3_ald.ray_pool import RayActorPool

    env = gym.make(env_id)
    policy = LstmPolicy(env.observation_space, env.action_space, lambda _: 1e-4)
    spec = ActorSpec(gym.spec(env_id), LstmPolicy, {}, env.observation_space, env.action_space, 20)
    kinds: dict[str, dict[str, Any] | None] = {
        f"{nodes} nodes": None,
        "1 node": {"resources": {_LABEL: 0.001}},
    }
    runs: dict[str, list[float]] = {kind: [] for kind in kinds}
    startup: dict[str, list[float]] = {kind: [] for kind in kinds}
    placed: dict[str, list[int]] = {}
    with LocalCluster(0) as cluster:
        cluster.add(**{_LABEL: 1000.0})
        for _ in range(nodes - 1):
            cluster.add()
        for round_ in range(rounds):
            order = list(kinds)[round_ % len(kinds) :] + list(kinds)[: round_ % len(kinds)]
            for kind in order:
                pool = RayActorPool(spec, n_actors, max_restarts=0, seed=round_, options=kinds[kind])
                pool.start(policy.state_dict(), version=1)
                try:
                    began, sps = pool_steps_per_second(pool, seconds, kind, n_actors)
                    placed[kind] = sorted(Counter(pool.placement().values()).values(), reverse=True)
                finally:
                    pool.stop()
                startup[kind].append(began)
                runs[kind].append(sps)
    medians = {f"{kind} ({n_actors} actors)": statistics.median(v) for kind, v in runs.items()}
    spread, one = (statistics.median(runs[kind]) for kind in kinds)
    return {
        "median_sps": medians,
        "runs_sps": runs,
        "startup_s": {kind: statistics.median(v) for kind, v in startup.items()},
        "actors_per_node": placed,
        "ratios": {f"{nodes} nodes / 1 node": spread / one},
        "publish": {f"{preset} {env}": publish_bytes(preset, env) for preset, env in PUBLISHED},
    }
