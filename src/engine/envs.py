"""One environment per agent, stepped together; episodes autoreset on the next step.

``gymnasium.make_vec`` gives the numpy-vectorised CartPole; other discrete-action
envs run in a ``SyncVectorEnv``. In both, the step after an episode's end is a
*reset step*: it returns the first observation of the next episode and reward 0,
and is not a transition.
"""

from __future__ import annotations

import warnings
from contextlib import contextmanager
from functools import cache

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv
from numpy.typing import NDArray

from src.engine.rng import RandomBits, Stream, random_bits, uniform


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


DRAWN_AHEAD = 64  # CartPole start states drawn per agent at a time


class PopulationEnv:
    """Environments for agents with the given seeds. Agent i's episodes depend only on seeds[i]. CartPole's start
    states are drawn by ``draw_bits``, numpy's Philox (``rng.random_bits``) or the same numbers from the kernels,
    ``DRAWN_AHEAD`` episodes per agent at a time (a call per reset step cost more than the draws)."""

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
            if gym.spec(env_id).vector_entry_point is not None and "CartPole" in env_id:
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

    def step(self, actions: NDArray[np.int64], reset_step: NDArray[np.bool_]):
        """Step every env; ``reset_step`` marks the envs whose previous step ended an episode."""
        obs, reward, terminated, truncated, _ = self.env.step(actions)
        obs = np.asarray(obs, dtype=np.float32)
        if self._cartpole and reset_step.any():
            agents = np.flatnonzero(reset_step)
            obs[agents] = self._draw_cartpole_starts(agents)
        return obs, np.asarray(reward, dtype=np.float32), np.asarray(terminated), np.asarray(truncated)

    def close(self) -> None:
        self.env.close()
