"""One environment per agent, stepped together; episodes autoreset on the next step.

Two backends behind one interface (``PopulationEnv``): ``gymnasium`` (``gymnasium.make_vec``'s numpy-vectorised
CartPole; other envs in a ``SyncVectorEnv``, one Python step per agent) and ``envpool`` (EnvPool's C++ batch of
envs, one call per step for all agents). In all, the step after an episode's end is a *reset step*: it returns
the first observation of the next episode and reward 0, and is not a transition; termination (the env's own end)
and truncation (the episode limit) are reported apart, both true where an episode ends by itself at the limit.
"""

from __future__ import annotations

import warnings
from abc import ABC, abstractmethod
from contextlib import contextmanager
from functools import cache
from importlib import metadata
from importlib.util import find_spec
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv
from numpy.typing import NDArray

from src.engine.rng import RandomBits, Stream, random_bits, uniform
from src.engine.spec import ENV_BACKENDS


@contextmanager
def quiet_versions():
    """CartPole-v0 is the paper's env: silence gymnasium's 'out of date' warning for it."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*is out of date")
        yield


@cache
def check_env(env_id: str) -> tuple[int, int]:
    """Return (observation size, number of actions); raise ValueError for unusable envs."""
    try:
        spec = gym.spec(env_id)
    except gym.error.Error:
        known = ", ".join(sorted(k for k in gym.registry if "/" not in k)[:12])
        raise ValueError(f"env.id: unknown environment {env_id!r}; registered ids include {known}, ...") from None
    with quiet_versions():
        env = gym.make(spec)
    try:
        if not isinstance(env.action_space, gym.spaces.Discrete):
            raise ValueError(f"env.id: {env_id!r} must have a Discrete action space, it has {env.action_space}")
        if not (isinstance(env.observation_space, gym.spaces.Box) and len(env.observation_space.shape) == 1):
            raise ValueError(
                f"env.id: {env_id!r} must have a flat Box observation space, it has {env.observation_space}"
            )
        return int(env.observation_space.shape[0]), int(env.action_space.n)
    finally:
        env.close()


@cache
def return_bounds(env_id: str, max_episode_steps: int | None = None) -> tuple[float, float] | None:
    """The least and greatest return of an episode, from the env's own per-step ``reward_range`` (which
    gymnasium's built-in envs no longer define; some others do) and its episode limit; None where the env
    defines no finite range or no limit. An episode has 1 to T steps, each rewarded within [low, high]."""
    check_env(env_id)
    with quiet_versions():
        env = gym.make(env_id, **({} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}))
    try:
        steps = env.spec.max_episode_steps if env.spec is not None else None
        low, high = getattr(env.unwrapped, "reward_range", (-np.inf, np.inf))
    finally:
        env.close()
    if steps is None or not (np.isfinite(low) and np.isfinite(high)):
        return None
    return float(min(low, steps * low)), float(max(high, steps * high))


Step = tuple[NDArray[np.float32], NDArray[np.float32], NDArray[np.bool_], NDArray[np.bool_]]


class PopulationEnv(ABC):
    """Environments for agents with the given seeds, stepped together: agent i's episodes depend only on seeds[i]
    (and its actions)."""

    @abstractmethod
    def reset(self) -> NDArray[np.float32]:
        """Every env's first observation, [agents, obs size]."""

    @abstractmethod
    def step(
        self, actions: NDArray[np.int64], reset_step: NDArray[np.bool_], running: NDArray[np.int64] | None = None
    ) -> Step:
        """Step the envs of the ``running`` agents (None: all; a backend may step the others too, whose outputs
        mean nothing): (next observation, reward, terminated, truncated). ``reset_step`` marks the envs whose
        previous step ended an episode: they return their next first observation, reward 0, neither flag."""

    env: Any  # the library's batch of envs

    def close(self) -> None:
        self.env.close()


def is_batched_cartpole(env_id: str) -> bool:
    """CartPole, whose vector env gymnasium itself batches in numpy (the paper's path)."""
    return gym.spec(env_id).vector_entry_point is not None and "CartPole" in env_id


@cache
def envpool_envs() -> frozenset[str]:
    """The env ids the installed EnvPool has (none where it is not installed)."""
    if find_spec("envpool") is None:
        return frozenset()
    import envpool

    return frozenset(envpool.list_all_envs())


def resolve_env_backend(backend: str, env_id: str) -> tuple[str, str]:
    """The backend that will step ``env_id``, and why ``auto`` chose it: gymnasium's batched CartPole for CartPole
    (the paper's numbers), else EnvPool where it has the env, else gymnasium. Raise ValueError for an unusable env."""
    if backend != "auto":
        return backend, ""
    check_env(env_id)
    if is_batched_cartpole(env_id):
        return "gymnasium", "gymnasium batches CartPole itself"
    if env_id in envpool_envs():
        return "envpool", f"EnvPool has {env_id}"
    why = "EnvPool is not installed" if find_spec("envpool") is None else f"EnvPool has no {env_id}"
    return "gymnasium", why


def check_env_backend(backend: str, env_id: str) -> None:
    """Raise ValueError if ``backend`` cannot step ``env_id`` here."""
    if backend == "envpool" and env_id not in envpool_envs():
        missing = "is not installed (pip install envpool)" if find_spec("envpool") is None else f"has no {env_id}"
        raise ValueError(f"env.backend: EnvPool {missing}; use env.backend=gymnasium (or auto)")


@cache
def env_backend_identity(backend: str) -> str:
    """The version of the library that steps the envs: part of a job's identity, as its numbers depend on it."""
    return f"{backend} {metadata.version(backend)}"


def population_env(
    backend: str,
    env_id: str,
    seeds: NDArray[np.uint64],
    max_episode_steps: int | None = None,
    draw_bits: RandomBits = random_bits,
) -> PopulationEnv:
    """The envs of ``backend`` (one of ``ENV_BACKENDS``) for agents with these seeds."""
    if backend not in ENV_BACKENDS:
        raise ValueError(f"env backend must be one of {ENV_BACKENDS}, got {backend!r}")
    check_env_backend(backend, env_id)
    envs = EnvPoolEnvs if backend == "envpool" else GymnasiumEnvs
    return envs(env_id, seeds, max_episode_steps, draw_bits)


DRAWN_AHEAD = 64  # CartPole start states drawn per agent at a time


class GymnasiumEnvs(PopulationEnv):
    """Gymnasium's envs. CartPole's start states are drawn by ``draw_bits``, numpy's Philox (``rng.random_bits``)
    or the same numbers from the kernels, ``DRAWN_AHEAD`` episodes per agent at a time (a call per reset step cost
    more than the draws); other envs' generators are seeded with the agents' seeds at the first reset."""

    def __init__(
        self,
        env_id: str,
        seeds: NDArray[np.uint64],
        max_episode_steps: int | None = None,
        draw_bits: RandomBits = random_bits,
    ) -> None:
        self.seeds, self.draw_bits = seeds, draw_bits
        self.resets = np.zeros(len(seeds), dtype=np.int64)
        limit = {} if max_episode_steps is None else {"max_episode_steps": max_episode_steps}
        with quiet_versions():
            if is_batched_cartpole(env_id):
                self.env = gym.make_vec(env_id, num_envs=len(seeds), vectorization_mode="vector_entry_point", **limit)
            else:
                self.env = gym.vector.SyncVectorEnv([lambda: gym.make(env_id, **limit)] * len(seeds))
        self._cartpole = isinstance(self.env.unwrapped, CartPoleVectorEnv)
        if self._cartpole:
            self._draw_ahead()

    def _draw_ahead(self) -> None:
        """Each agent's next ``DRAWN_AHEAD`` start states, in one call: its k-th episode starts from counter k of
        its RESET stream, four uniforms in [-0.05, 0.05)."""
        counters = (self.resets[:, None] + np.arange(DRAWN_AHEAD)).ravel()
        seeds = np.repeat(self.seeds, DRAWN_AHEAD)
        starts = uniform(seeds, Stream.RESET, counters, 4, self.draw_bits) * 0.1 - 0.05
        self.drawn_ahead, self.drawn_from = starts.reshape(len(self.seeds), DRAWN_AHEAD, 4), self.resets.copy()

    def _draw_cartpole_starts(self, agents: NDArray[np.int64]) -> NDArray[np.float32]:
        """Replace the vector env's shared-RNG start states by the agents' own (see ``_draw_ahead``)."""
        ahead = self.resets[agents] - self.drawn_from[agents]
        if ahead.max() >= DRAWN_AHEAD:
            self._draw_ahead()
            ahead = self.resets[agents] - self.drawn_from[agents]
        starts = self.drawn_ahead[agents, ahead]
        self.env.unwrapped.state[:, agents] = starts.T
        self.resets[agents] += 1
        return starts.astype(np.float32)

    def reset(self) -> NDArray[np.float32]:
        obs, _ = self.env.reset(seed=[int(s) for s in self.seeds] if not self._cartpole else None)
        if self._cartpole:
            obs = self._draw_cartpole_starts(np.arange(len(self.seeds)))
        return np.asarray(obs, dtype=np.float32)

    def step(
        self, actions: NDArray[np.int64], reset_step: NDArray[np.bool_], running: NDArray[np.int64] | None = None
    ) -> Step:
        obs, reward, terminated, truncated, _ = self.env.step(actions)  # all: a vector env steps every env
        obs = np.asarray(obs, dtype=np.float32)
        if self._cartpole and reset_step.any():
            agents = np.flatnonzero(reset_step)
            obs[agents] = self._draw_cartpole_starts(agents)
        return obs, np.asarray(reward, dtype=np.float32), np.asarray(terminated), np.asarray(truncated)


NO_LIMIT = 2**31 - 1  # EnvPool's episode limit is an int32


def envpool_seeds(seeds: NDArray[np.uint64], draw_bits: RandomBits = random_bits) -> NDArray[np.int64]:
    """Each agent's EnvPool seed (its env's own mt19937; EnvPool takes an int32): the first number of the agent's
    ENV stream, 31 bits of it. Agents with one seed share their env's draws, as in the gymnasium backend."""
    return (draw_bits(seeds, Stream.ENV, 0, 1)[:, 0] >> 1).astype(np.int64)


class EnvPoolEnvs(PopulationEnv):
    """EnvPool's envs in one synchronous batch: agent i is env i, seeded by ``envpool_seeds``, on one thread (the
    workers already use the cores). The episode limit is this class's, not EnvPool's: EnvPool reports an episode
    that ends by itself on the limit's step as truncated only (``terminated = done & ~trunc``), where gymnasium
    reports it terminated (and truncated), so EnvPool's own limit is set one step beyond, never reached, and an
    env the limit truncates is reset here on its reset step; EnvPool autoresets the envs whose episode it ended."""

    def __init__(
        self,
        env_id: str,
        seeds: NDArray[np.uint64],
        max_episode_steps: int | None = None,
        draw_bits: RandomBits = random_bits,
    ) -> None:
        self.limit = max_episode_steps if max_episode_steps is not None else gym.spec(env_id).max_episode_steps
        beyond = NO_LIMIT if self.limit is None else min(self.limit + 1, NO_LIMIT)
        env_seeds = envpool_seeds(seeds, draw_bits).tolist()
        with warnings.catch_warnings():  # EnvPool's Box spaces are float64 bounds gymnasium casts to float32
            warnings.filterwarnings("ignore", message=".*precision lowered")
            import envpool

            self.env = envpool.make_gymnasium(
                env_id, num_envs=len(seeds), seed=env_seeds, max_episode_steps=beyond, num_threads=1
            )
            sizes = (self.env.observation_space.shape[0], int(self.env.action_space.n))
        if sizes != check_env(env_id):
            raise ValueError(f"env.backend: EnvPool's {env_id} has (obs size, actions) {sizes}, not gymnasium's")
        self.obs_size = sizes[0]
        self.elapsed = np.zeros(len(seeds), dtype=np.int64)
        self.ended = np.zeros(len(seeds), dtype=np.bool_)  # EnvPool ended the episode: it autoresets on the next step

    def reset(self) -> NDArray[np.float32]:
        obs, _ = self.env.reset()
        self.elapsed[:], self.ended[:] = 0, False
        return np.asarray(obs, dtype=np.float32)

    def step(
        self, actions: NDArray[np.int64], reset_step: NDArray[np.bool_], running: NDArray[np.int64] | None = None
    ) -> Step:
        active = np.zeros(len(actions), dtype=np.bool_)
        active[slice(None) if running is None else running] = True
        cut = active & reset_step & ~self.ended  # truncated here, still running in EnvPool: reset here
        stepped = np.flatnonzero(active & ~cut)
        if len(stepped) == len(actions):
            obs, reward, terminated, _, _ = self.env.step(actions)
        else:
            obs, reward = np.zeros((len(actions), self.obs_size), dtype=np.float32), np.zeros(len(actions), np.float32)
            terminated = np.zeros(len(actions), dtype=np.bool_)
            if cut.any():
                first, info = self.env.reset(np.flatnonzero(cut))
                obs[info["env_id"]] = first
            if len(stepped):
                after, r, term, _, info = self.env.step(actions[stepped], stepped)
                obs[info["env_id"]], reward[info["env_id"]], terminated[info["env_id"]] = after, r, term
        self.elapsed = np.where(reset_step, 0, self.elapsed + active)
        self.ended = np.asarray(terminated, dtype=np.bool_)
        truncated = active & (self.elapsed >= (self.limit or NO_LIMIT))
        return np.asarray(obs, dtype=np.float32), np.asarray(reward, dtype=np.float32), self.ended.copy(), truncated
