"""What both engines keep per agent besides the networks: row i of each array is agent i.

The replay memory, the episode bookkeeping and this step's inputs and outputs are numpy arrays, so the
loop (``loop.py``) reads them the same way whichever engine updates them. An engine implements ``act``,
``remember_and_learn``, ``sync_targets`` and ``weights`` over its stacked per-agent networks.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from src.engine.rng import RandomBits, Stream, random_bits, uniform
from src.engine.spec import AgentSpec, SharedSpec, exploration_schedule

EPISODE_SUMS = ("ep_return", "ep_length", "ep_max_q", "ep_loss", "ep_grad_steps")


def glorot_uniform(seeds: NDArray[np.uint64], index: int, fan_in: int, fan_out: int) -> NDArray[np.float64]:
    """Keras' default weights of the index-th weight matrix, [agents, fan_in, fan_out]: uniform in +-sqrt(6 /
    (fan_in + fan_out)), from the INIT stream."""
    limit = math.sqrt(6.0 / (fan_in + fan_out))
    draws = uniform(seeds, Stream.INIT, index, fan_in * fan_out)
    return ((draws * 2 - 1) * limit).reshape(len(seeds), fan_in, fan_out)


class PopulationState(ABC):
    """The per-agent arrays both engines share. They are allocated once and only ever updated in place (the C
    kernels hold their addresses)."""

    random_bits: RandomBits = staticmethod(random_bits)  # the engine's draw of the streams (the same numbers)

    def __init__(
        self, shared: SharedSpec, agents: Sequence[AgentSpec], obs_size: int, n_actions: int, extra_columns: int = 0
    ) -> None:
        n, episodes = len(agents), shared.episodes
        self.shared, self.obs_size, self.n_actions = shared, obs_size, n_actions
        self.seeds = np.array([a.seed for a in agents], dtype=np.uint64)
        self.lr = np.array([a.lr for a in agents], dtype=np.float64)
        self.gamma = np.array([a.gamma for a in agents], dtype=np.float32)
        self.capacity = np.array([a.capacity for a in agents], dtype=np.int64)
        self.batch_size = np.array([a.batch_size for a in agents], dtype=np.int64)
        self.fit_batch_size = np.array([a.fit_batch_size or a.batch_size for a in agents], dtype=np.int64)
        self.sync_every = np.array([a.target_sync_episodes for a in agents], dtype=np.int64)
        self.truncation_as_terminal = np.array([a.truncation_as_terminal for a in agents], dtype=np.bool_)
        self.double_q = np.array([a.double for a in agents], dtype=np.bool_)
        self.huber = np.array([a.loss == "huber" for a in agents], dtype=np.bool_)
        self.chunk_targets = np.array([a.fit_targets == "chunk" for a in agents], dtype=np.bool_)
        self.schedule = np.stack([exploration_schedule(a, episodes) for a in agents])  # temperature or epsilon
        # a transition: s, s', a, r, terminal, then the engine's own columns
        self.transition = 2 * obs_size + 3 + extra_columns
        self.memory = np.zeros((n, int(self.capacity.max()), self.transition), dtype=np.float32)
        self.write = np.zeros(n, dtype=np.int64)  # next FIFO slot
        self.stored = np.zeros(n, dtype=np.int64)
        self.learning = np.zeros(n, dtype=np.bool_)  # memory filled and a training episode running
        self.episode = np.zeros(n, dtype=np.int64)  # training episodes finished
        self.episode_sums = np.zeros((len(EPISODE_SUMS), n))  # this episode's sums, a row each (named views)
        for name, row in zip(EPISODE_SUMS, self.episode_sums, strict=True):
            setattr(self, name, row)
        self.adam_t = np.zeros(n, dtype=np.int64)  # Adam steps taken, per agent
        # this step's inputs and outputs
        self.running = np.arange(n, dtype=np.int64)
        self.n_running = n
        self.obs = np.zeros((n, obs_size), dtype=np.float32)
        self.next_obs = np.zeros((n, obs_size), dtype=np.float32)
        self.reward = np.zeros(n, dtype=np.float32)
        self.terminated, self.truncated, self.reset_step = (np.zeros(n, dtype=np.bool_) for _ in range(3))
        self.actions = np.zeros(n, dtype=np.int64)
        self.max_q = np.zeros(n, dtype=np.float32)

    @property
    def running_now(self) -> NDArray[np.int64]:
        return self.running[: self.n_running]

    def keep_running(self, keep: NDArray[np.bool_]) -> None:
        """Drop the agents of ``running`` where ``keep`` is False: they cost no compute from now on."""
        kept = self.running_now[keep]
        self.running[: len(kept)] = kept
        self.n_running = len(kept)

    @abstractmethod
    def act(self, step: int) -> None:
        """1. Each running agent picks its action (``actions``) and records max_a Q(s, a)."""

    @abstractmethod
    def remember_and_learn(self, step: int) -> None:
        """2.-3. Store each running agent's transition; if it is learning, fit one epoch on its minibatch."""

    @abstractmethod
    def sync_targets(self, agents: NDArray[np.int64]) -> None:
        """Copy the online weights of ``agents`` to their target networks."""

    @abstractmethod
    def weights(self, agent: int) -> dict[str, NDArray[np.float32]]:
        """The agent's online network as the state_dict of its torch module (numpy arrays)."""
