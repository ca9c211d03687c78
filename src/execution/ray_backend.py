"""Parts as Ray tasks (``hydra.launcher.backend=ray``): a local Ray sized to the workers, or a running cluster.

Ray is an optional extra (``pip install -e '.[ray]'``); this module is imported only when the Ray backend
is chosen. Each part is one task (one CPU) running ``execute``; its agents' results come back when the
task ends, and the driver receives them as tasks finish. Workers import this project as installed on
their node (on a remote cluster, install it there or ship it with a Ray ``runtime_env``).
"""

from __future__ import annotations

import logging
from collections.abc import Sequence

import ray

from src.execution.backends import Receive, Starting
from src.execution.execute import Part, execute
from src.population import AgentResult

log = logging.getLogger(__name__)


@ray.remote(num_cpus=1)
def _execute(part: Part) -> tuple[str, list[tuple[int, AgentResult]]]:
    """One part on a Ray worker: its node's id and every agent's (key, result)."""
    results: list[tuple[int, AgentResult]] = []
    execute(part, lambda key, result: results.append((key, result)))
    return ray.get_runtime_context().get_node_id(), results


class RayBackend:
    """``address`` None starts a local Ray with ``workers`` CPUs (once per process); ``auto`` or
    ``ray://host:port`` joins a running cluster, whose CPUs then bound how many parts run at once."""

    def __init__(self, workers: int = 2, address: str | None = None) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers, self.address = workers, address
        self.nodes: set[str] = set()  # the nodes that ran parts

    def _connect(self) -> None:
        if ray.is_initialized():
            return
        if self.address is None:
            ray.init(num_cpus=self.workers, include_dashboard=False, logging_level=logging.WARNING)
        else:
            ray.init(address=self.address, logging_level=logging.WARNING)
        log.info("Ray: %s CPUs on %d nodes", ray.cluster_resources().get("CPU"), len(ray.nodes()))

    def run(self, parts: Sequence[Part], receive: Receive, starting: Starting) -> None:
        self._connect()
        pending = []
        try:
            for part in parts:  # submitted costliest first; each starts when the cluster has a free CPU
                starting(part)
                pending.append(_execute.remote(part))
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                node, results = ray.get(done[0])
                self.nodes.add(node)
                receive(results)
        finally:
            for ref in pending:
                ray.cancel(ref, force=True)
