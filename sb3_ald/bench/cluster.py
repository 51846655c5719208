"""A Ray cluster of several nodes on this machine, for the tests and the benches: Ray's own multi-node
harness (``ray.cluster_utils.Cluster``, one raylet per node, each with its own CPUs and object store).

Every node and the driver use the loopback address, so no traffic leaves the machine. Ray takes the
loopback for each node's address where it is not to form a cluster of several machines
(``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``, read once, when Ray is imported); this module sets it, so it must
be imported before Ray is. The head holds the driver (and the learner) and no CPU, so actors go to the
other nodes only.
"""

from __future__ import annotations

import os
import sys
from typing import Any

LOOPBACK = "127.0.0.1"
os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
os.environ.setdefault("RAY_worker_niceness", "0")  # Ray nices its workers, which a loaded machine starves


class LocalCluster:
    """A head without CPUs and ``nodes`` actor nodes of ``cpus`` CPUs each, the driver connected to it.

    :param nodes: actor nodes to start with.
    :param cpus: CPUs of each actor node (Ray's bookkeeping: they all share this machine's cores).
    :param runtime_env: Ray's runtime env of the workers (for example a ``PYTHONPATH``).
    """

    def __init__(self, nodes: int, cpus: int = 2, runtime_env: dict[str, Any] | None = None) -> None:
        import ray
        from ray._private import ray_constants
        from ray.cluster_utils import Cluster

        if ray_constants.ENABLE_RAY_CLUSTER:
            raise RuntimeError(
                "LocalCluster keeps every node on the loopback, which Ray decides when it is imported: "
                "import sb3_ald.bench.cluster before ray, or set RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0"
            )
        self.cpus = cpus
        self.cluster = Cluster(
            initialize_head=True,
            head_node_args={"num_cpus": 0, "node_ip_address": LOOPBACK, "include_dashboard": False},
        )
        self.actor_nodes: list[Any] = []
        try:
            for _ in range(nodes):
                self.add()
            ray.init(address=self.cluster.address, log_to_driver=False, runtime_env=runtime_env)
        except BaseException:
            self.close()
            raise

    def add(self, **resources: float) -> Any:
        """Start one more actor node, with these custom resources (labels); returns Ray's node handle."""
        node = self.cluster.add_node(num_cpus=self.cpus, node_ip_address=LOOPBACK, resources=resources)
        self.actor_nodes.append(node)
        return node

    def remove(self, node: Any) -> None:
        """Kill an actor node's raylet and workers, as a machine lost."""
        self.actor_nodes.remove(node)
        self.cluster.remove_node(node)

    def ids(self) -> set[str]:
        """The Ray node ids of the actor nodes."""
        return {node.node_id for node in self.actor_nodes}

    def close(self) -> None:
        """Disconnect the driver and stop every node (no raylet or worker outlives it)."""
        if "ray" in sys.modules:
            import ray

            ray.shutdown()
        self.cluster.shutdown()

    def __enter__(self) -> LocalCluster:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
