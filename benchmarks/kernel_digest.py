"""A digest of the native engine's results: every curve and weight of 5 mixed agents (MSE and Huber, DQN and Double
DQN, fit chunks of 32, 7 and the whole minibatch) on 6 networks, 12 episodes each. Run it before and after a change to
the kernels, in the same build (``DDQN_STABILITY_BUILD=native`` or ``portable``): the same digest means the same
numbers, to the bit, on this CPU.

    python benchmarks/kernel_digest.py
"""

from __future__ import annotations

import hashlib
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from src.engine.loop import train_population  # noqa: E402
from src.engine.spec import CURVES, AgentSpec, NetworkSpec, SharedSpec  # noqa: E402

AGENTS = [
    AgentSpec(seed=seed, capacity=capacity, batch_size=batch, fit_batch_size=fit, loss=loss, double=double)
    for seed, (capacity, batch, fit, loss, double) in enumerate(
        [
            (50, 10, 32, "mse", True),
            (500, 150, 32, "huber", True),
            (200, 100, None, "mse", False),
            (950, 50, 7, "mse", True),
            (100, 33, 32, "huber", False),
        ]  # fmt: skip
    )
]
NETWORKS = [(16, 16), (24,), (64, 64), (5, 3), (32, 16, 8), (1,)]


def main() -> None:
    digest, start = hashlib.sha1(), time.perf_counter()
    for hidden in NETWORKS:
        shared = SharedSpec(episodes=12, network=NetworkSpec(kwargs=(("hidden_sizes", hidden),)))
        for result in train_population(shared, AGENTS):
            for name in CURVES:
                digest.update(np.ascontiguousarray(getattr(result, name)).tobytes())
            for name in sorted(result.weights):
                digest.update(np.ascontiguousarray(result.weights[name]).tobytes())
    print(f"{digest.hexdigest()[:16]} ({time.perf_counter() - start:.1f} s)")


if __name__ == "__main__":
    main()
