"""Parts as Ray tasks (``hydra.launcher.backend=ray``): a local Ray sized to the workers, or a running cluster.

Ray is an optional extra (``pip install -e '.[ray]'``); this module is imported only when the Ray backend
is chosen. Each part is one streaming task (one CPU) running ``execute``; each agent's result streams
back to the driver as the agent finishes. Workers import this project as installed on
their node (on a remote cluster, install it there or ship it with a Ray ``runtime_env``).
"""

from __future__ import annotations

import logging
import queue
import threading
from collections.abc import Iterator, Sequence

import ray

from src.engine.spec import AgentResult
from src.execution.backends import Receive, Starting
from src.execution.execute import Part, execute

log = logging.getLogger(__name__)


_END = None


# A part whose node dies (its raylet killed, the host lost) runs again on a node that is alive, up to 3 times
# (Ray's retries of system failures; an error in training is never retried): training is deterministic, so its
# results are those the lost node would have sent.
@ray.remote(num_cpus=1, num_returns="streaming", scheduling_strategy="SPREAD", max_retries=3)
def _execute(part: Part) -> Iterator[tuple[str, int, AgentResult]]:
    """One part on a Ray worker, as a streaming task: (node id, key, result) for each agent as it finishes.

    ``execute`` calls back per agent; it runs in a thread of the task so that the task can yield meanwhile.
    """
    node = ray.get_runtime_context().get_node_id()
    arrived: queue.SimpleQueue = queue.SimpleQueue()

    def work() -> None:
        try:
            execute(part, lambda key, result: arrived.put((key, result)))
        except BaseException as error:  # noqa: BLE001  raised again in the task below
            arrived.put(error)
        arrived.put(_END)

    threading.Thread(target=work, daemon=True).start()
    while (item := arrived.get()) is not _END:
        if isinstance(item, BaseException):
            raise item
        yield node, *item


class RayBackend:
    """``address`` None starts a local Ray of its own with ``workers`` CPUs (once per process); ``auto`` or
    ``ray://host:port`` joins a running cluster, and then ``workers`` is the cluster's CPU count: each
    population is split into that many parts, so that the whole cluster trains it."""

    def __init__(self, workers: int = 2, address: str | None = None) -> None:
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.local_workers, self.address = workers, address
        self.nodes: set[str] = set()  # the nodes that ran parts

    @property
    def workers(self) -> int:
        if self.address is None:
            return self.local_workers
        self._connect()
        return max(1, int(ray.cluster_resources().get("CPU", 1)))

    def _connect(self) -> None:
        if ray.is_initialized():
            return
        if self.address is None:
            # "local": a new Ray of its own, even where another runs on this machine (ray.init would join the last
            # cluster started here, found in /tmp/ray, and refuse the CPU count)
            ray.init(
                address="local", num_cpus=self.local_workers, include_dashboard=False, logging_level=logging.WARNING
            )
        else:
            ray.init(address=self.address, logging_level=logging.WARNING)
        log.info("Ray: %s CPUs on %d nodes", ray.cluster_resources().get("CPU"), len(ray.nodes()))

    def run(self, parts: Sequence[Part], receive: Receive, starting: Starting) -> None:
        self._connect()
        streams = []
        try:
            for part in parts:  # submitted costliest first; each starts when the cluster has a free CPU
                streams.append(_execute.remote(part))
                starting(part)
            while streams:
                (ready, *_), _ = ray.wait(streams, num_returns=1)
                try:
                    node, key, result = ray.get(next(ready))
                except StopIteration:
                    streams.remove(ready)
                    continue
                self.nodes.add(node)
                receive([(key, result)])
        finally:
            for stream in streams:
                ray.cancel(stream, force=True)
