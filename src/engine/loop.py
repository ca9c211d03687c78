"""Double DQN (Witte, section 3 and 5.1) for a population of independent agents, trained in lockstep.

A single run is a population of one. Agent i's state is row i of arrays stacked along a leading agent
dimension (weights, target network, Adam moments and step counts, replay memory, episode counters),
which the engine (``native``: the C kernels; ``torch``) updates in place, with the same operations for
an agent whatever the population, so a member's curve does not depend on the others. This loop steps
the envs together and keeps the episodes; it is the same for both engines.

One lockstep step, for every agent still running:
  1. act with Boltzmann (softmax of Q / temperature) or epsilon-greedy exploration;
  2. step its env and store the transition (s, a, r, s', terminal) in its FIFO memory;
  3. if its memory has been filled, sample its minibatch uniformly, compute the
     Double DQN targets (eq. 3; or DQN's) with the weights before this step, and fit
     "one epoch" on them: ceil(batch / fit_batch_size) Adam steps, as Keras' fit does;
  4. at the end of an episode, record its return and every ``target_sync_episodes``
     episodes copy the online weights to the target network.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from functools import cache
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from src.engine.envs import check_env, population_env
from src.engine.kernels import build_identity, cpu_model, library
from src.engine.spec import AgentResult, AgentSpec, SharedSpec, check_specs
from src.engine.state import EPISODE_SUMS, PopulationState


def resolve_engine(engine: str, device: str) -> tuple[str, str, str]:
    """The engine and device that will train: ``auto`` is native where the kernels build, else torch; a torch
    device ``auto`` is cuda where a GPU is at hand, else cpu. Returns (engine, device, why), ``why`` saying
    why auto chose torch (else empty). Raise RuntimeError if native was asked for and the kernels do not
    build, ValueError for an unavailable device."""
    why = ""
    if engine in ("auto", "native"):
        try:
            library()
            return "native", "cpu", why
        except RuntimeError as error:
            if engine == "native":
                raise
            why = str(error).split("\n")[0]
    from src.engine.torch_engine import resolve_device

    return "torch", resolve_device(device), why


@cache
def engine_source() -> str:
    """A digest of the engine's own code (its modules and the kernels' C source): how numbers are computed,
    such as the random streams, is part of what they depend on."""
    digest = hashlib.sha1()
    for path in sorted([*Path(__file__).parent.glob("*.py"), *Path(__file__).parent.glob("*.c")]):
        digest.update(path.name.encode() + path.read_bytes())
    return digest.hexdigest()[:12]


@cache
def engine_identity(engine: str, device: str) -> str:
    """What an engine's numbers depend on besides the config: the engine's code, and the kernels' build, or
    torch's version and device (and the CPU, whose instructions torch's kernels pick). Part of each job's
    identity, so a sweep resumed elsewhere, or after an upgrade that changes the numbers, never mixes them."""
    if engine == "native":
        return f"{build_identity()} | engine {engine_source()}"
    import torch

    cpu = [cpu_model()] if device == "cpu" else []
    return " | ".join(["torch " + torch.__version__, device, *cpu, f"engine {engine_source()}"])


@cache
def check_network(shared: SharedSpec) -> None:
    """Raise ValueError if the torch engine cannot build the network of ``shared`` for its env (a module that does
    not import, a keyword it does not take, buffers); the native engine's networks are checked by its specs."""
    if shared.engine != "torch":
        return
    from src.engine.networks import build_network

    obs_size, n_actions = check_env(shared.env_id)
    try:
        build_network(shared.network, obs_size, n_actions)
    except TypeError as error:
        raise ValueError(f"agent.network: {shared.network.target} cannot be built from its keys ({error})") from None


def make_population(shared: SharedSpec, agents: Sequence[AgentSpec], obs_size: int, n_actions: int) -> PopulationState:
    """The engine's state for these agents."""
    if shared.engine == "torch":
        from src.engine.torch_engine import TorchPopulation  # torch is imported only where it trains

        return TorchPopulation(shared, agents, obs_size, n_actions)
    from src.engine.native import NativePopulation

    return NativePopulation(shared, agents, obs_size, n_actions)


RETURN = EPISODE_SUMS.index("ep_return")
Progress = Callable[[int, int], None]  # (agents finished, agents in the population)
AgentDone = Callable[[int, AgentResult], None]  # (index in agents, its result), as soon as it has finished
StopEarly = Callable[[int, NDArray[np.float64]], bool]  # (index, returns so far) -> stop this agent now?


def agent_result(
    by_episode: NDArray[np.float64], schedule: NDArray[np.float64], env_steps: int, weights: dict
) -> AgentResult:
    """An agent's curves from its sums per episode (``EPISODE_SUMS`` by episode; NaN after its last episode)."""
    ep_return, ep_length, ep_max_q, ep_loss, ep_grad_steps = by_episode
    return AgentResult(
        episode_return=ep_return,
        episode_length=ep_length,
        loss=ep_loss / np.maximum(ep_grad_steps, 1),
        exploration=np.where(np.isnan(ep_length), np.nan, schedule),
        mean_max_q=ep_max_q / ep_length,
        grad_steps=ep_grad_steps,
        env_steps=env_steps,
        weights=weights,
    )


def train_population(
    shared: SharedSpec,
    agents: Sequence[AgentSpec],
    progress: Progress | None = None,
    on_agent_done: AgentDone | None = None,
    stop_early: StopEarly | None = None,
) -> list[AgentResult]:
    """Train every agent for ``shared.episodes`` episodes; the results are in the order of ``agents``.

    ``stop_early`` is asked at each of an agent's episode ends; an agent it stops (a pruned trial's)
    is dropped at once, and its curves are NaN after its last episode.
    """
    obs_size, n_actions = check_env(shared.env_id)
    check_specs(shared, agents)
    n, episodes = len(agents), shared.episodes
    pop = make_population(shared, agents, obs_size, n_actions)
    by_episode = np.zeros((len(EPISODE_SUMS), n, episodes))  # agent i's EPISODE_SUMS[k] of episode e at [k, i, e]
    results: list[AgentResult] = [None] * n  # type: ignore[list-item]
    filling = np.ones(n, dtype=np.bool_)  # its memory not yet full (or no reset since): no training episode yet
    n_filling = n
    env = population_env(shared.env_backend, shared.env_id, pop.seeds, shared.max_episode_steps, pop.random_bits)
    pop.obs[:] = env.reset()
    step = 0
    while pop.n_running:
        pop.act(step)
        next_obs, reward, terminated, truncated = env.step(pop.actions, pop.reset_step, pop.running_now)
        pop.next_obs[:], pop.reward[:], pop.terminated[:], pop.truncated[:] = next_obs, reward, terminated, truncated
        pop.remember_and_learn(step)

        # 4. episode ends: record the sums, sync the target network every target_sync_episodes episodes
        done = ~pop.reset_step & (terminated | truncated)
        ended = np.flatnonzero(pop.learning & done)  # the learning agents are running
        if len(ended):
            e = pop.episode[ended]
            by_episode[:, ended, e] = pop.episode_sums[:, ended]
            pop.episode_sums[:, ended] = 0.0
            pop.episode[ended] = e = e + 1
            if stop_early is not None:
                for i in ended[e < episodes]:
                    if stop_early(int(i), by_episode[RETURN, i, : pop.episode[i]]):
                        by_episode[:, i, pop.episode[i] :] = np.nan
                        pop.episode[i] = episodes
                e = pop.episode[ended]
            sync = ended[e % pop.sync_every[ended] == 0]
            if len(sync):
                pop.sync_targets(sync)
            finished = ended[e >= episodes]
            if len(finished):
                pop.learning[finished] = False
                pop.keep_running(pop.episode[pop.running_now] < episodes)
                for i in finished:
                    results[i] = agent_result(by_episode[:, i], pop.schedule[i], step + 1, pop.weights(i))
                    if on_agent_done is not None:
                        on_agent_done(int(i), results[i])
                if progress is not None:
                    progress(n - pop.n_running, n)

        # 5. a training episode starts at the first reset once the memory is full
        if n_filling:
            starting = np.flatnonzero(filling & pop.reset_step & (pop.stored >= pop.capacity))
            pop.learning[starting], filling[starting] = True, False
            n_filling -= len(starting)
        pop.reset_step[:] = done
        pop.obs[:] = next_obs
        step += 1
    env.close()
    return results
