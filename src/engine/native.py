"""The native engine: the C kernels of ``population.c`` update each agent's rows in place, one agent at a time
with the same operations whatever the population, so a member's curve does not depend on the others.

The kernels keep, besides the shared state, each agent's flat parameters (per layer W[in, out] row-major,
then b), its target network, Adam moments, and a cache of Q_target(s', .) per stored transition, refreshed
at every target sync (exact: the target network is fixed in between).
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from src.engine.kernels import Population, library
from src.engine.spec import AgentSpec, SharedSpec
from src.engine.state import PopulationState, glorot_uniform

LINE = 16  # floats in a 64-byte cache line


def line_aligned(shape: tuple[int, ...]) -> NDArray[np.float32]:
    """Zeros whose first element starts a cache line."""
    size = math.prod(shape)
    buffer = np.zeros(size + LINE, dtype=np.float32)
    start = (-buffer.ctypes.data // buffer.itemsize) % LINE
    return buffer[start : start + size].reshape(shape)


def layer_sizes(obs_size: int, hidden_sizes: Sequence[int], n_actions: int) -> NDArray[np.int64]:
    """Units per layer, input first (section 5.1: dense ReLU layers, linear output)."""
    return np.array([obs_size, *hidden_sizes, n_actions], dtype=np.int64)


def glorot_init(seeds: NDArray[np.uint64], sizes: NDArray[np.int64]) -> NDArray[np.float32]:
    """Keras' defaults: glorot-uniform weights, zero biases; [agents, params], per layer W[in, out] then b."""
    parts = []
    for layer, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        parts.append(glorot_uniform(seeds, layer, int(fan_in), int(fan_out)).reshape(len(seeds), -1))
        parts.append(np.zeros((len(seeds), fan_out)))
    return np.concatenate(parts, axis=1).astype(np.float32)


def mlp_state_dict(sizes: NDArray[np.int64], params: NDArray[np.float32]) -> dict[str, NDArray[np.float32]]:
    """One agent's flat kernel parameters as the state_dict of ``networks.MLP`` (Linear weights are [out, in])."""
    state, offset = {}, 0
    for layer, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        w = params[offset : offset + fan_in * fan_out].reshape(fan_in, fan_out)
        offset += fan_in * fan_out
        state[f"{2 * layer}.weight"] = np.ascontiguousarray(w.T)
        state[f"{2 * layer}.bias"] = params[offset : offset + fan_out].copy()
        offset += fan_out
    return state


def mse_gradient(
    sizes: NDArray[np.int64], params: NDArray[np.float32], x: NDArray, taken: NDArray, y: NDArray, weight: NDArray
) -> tuple[NDArray[np.float32], float]:
    """The kernels' gradient of L = sum_j weight_j (Q(x_j, a_j) - y_j)^2 for one agent, and L; x is [samples, obs]."""
    params = np.ascontiguousarray(params, dtype=np.float32)
    arrays = [np.ascontiguousarray(x.T, dtype=np.float32), np.ascontiguousarray(taken, dtype=np.int64)]
    arrays += [np.ascontiguousarray(v, dtype=np.float32) for v in (y, weight)]
    grad = np.empty_like(params)
    pointers = [a.ctypes.data for a in (params, *arrays)]
    loss = library().mse_gradient(sizes.ctypes.data, len(sizes) - 1, *pointers, len(y), grad.ctypes.data)
    if loss < 0:
        raise MemoryError("the gradient kernel could not allocate its scratch memory")
    return grad, loss


def kernel_sample_slots(seed: int, step: int, capacity: int, batch: int, with_replacement: bool) -> NDArray[np.int64]:
    """The kernels' own draw of an agent's minibatch at a step (``rng.sample_slots`` is the same in numpy)."""
    slots, draws, scratch = np.empty(batch, dtype=np.int64), np.empty(batch, np.uint32), np.empty(capacity, np.int64)
    library().sample_slots(
        seed, step, capacity, batch, with_replacement, scratch.ctypes.data, draws.ctypes.data, slots.ctypes.data
    )
    return slots


def kernel_random_bits(seeds: NDArray[np.uint64], stream: int, counters: NDArray, size: int) -> NDArray[np.uint32]:
    """The kernels' own random numbers (``rng.random_bits`` is the same in numpy)."""
    seeds = np.ascontiguousarray(seeds, dtype=np.uint64)
    counters = np.asarray(counters, dtype=np.int64)  # one per seed, or one for all
    if counters.shape != seeds.shape:
        counters = np.ascontiguousarray(np.broadcast_to(counters, seeds.shape))
    out = np.empty((len(seeds), size), dtype=np.uint32)
    library().random_bits(seeds.ctypes.data, len(seeds), stream, counters.ctypes.data, size, out.ctypes.data)
    return out


class NativePopulation(PopulationState):
    """The shared arrays, the networks as flat numpy rows, and the ctypes struct that hands them to the kernels."""

    random_bits = staticmethod(kernel_random_bits)

    def __init__(self, shared: SharedSpec, agents: Sequence[AgentSpec], obs_size: int, n_actions: int) -> None:
        # + the Q_target cache, and padding to whole cache lines: a minibatch's scattered rows are one line each,
        # read by the kernels 16 floats (one vector) at a time
        columns = 2 * obs_size + 3 + n_actions
        super().__init__(shared, agents, obs_size, n_actions, extra_columns=n_actions + -columns % LINE)
        self.memory = line_aligned(self.memory.shape)
        self.sizes = layer_sizes(obs_size, shared.network.hidden_sizes, n_actions)
        self.params = glorot_init(self.seeds, self.sizes)  # online network [n, P]
        self.target = self.params.copy()  # the target network starts with the online weights
        self.adam_m, self.adam_v = np.zeros_like(self.params), np.zeros_like(self.params)
        arrays = {name: value for name, value in vars(self).items() if name in Population.ARRAYS}
        assert arrays.keys() == Population.ARRAYS and all(a.flags.c_contiguous for a in arrays.values())
        self.struct = Population(
            n_layers=len(self.sizes) - 1,
            n_params=self.params.shape[1],
            n_units=int(self.sizes.sum()),
            obs_size=obs_size,
            n_actions=n_actions,
            capacity_max=self.memory.shape[1],
            transition=self.transition,
            episodes=shared.episodes,
            n_running=self.n_running,
            boltzmann=shared.exploration == "boltzmann",
            with_replacement=shared.sample_with_replacement,
            beta1=shared.adam_betas[0],
            beta2=shared.adam_betas[1],
            adam_eps=shared.adam_eps,
            batch_max=int(self.batch_size.max()),
            **{name: value.ctypes.data for name, value in arrays.items()},
        )
        self.scratch = line_aligned((library().scratch_floats(ctypes.byref(self.struct)),))  # the kernels' own
        self.struct.scratch = self.scratch.ctypes.data

    def _at(self, step: int) -> ctypes._Pointer:
        self.struct.step, self.struct.n_running = step, self.n_running
        return ctypes.byref(self.struct)

    def act(self, step: int) -> None:
        library().act(self._at(step))

    def remember_and_learn(self, step: int) -> None:
        library().remember_and_learn(self._at(step))

    def sync_targets(self, agents: NDArray[np.int64]) -> None:
        """Copy the online weights to the target networks of ``agents``, and refresh their cached Q_target."""
        self.target[agents] = self.params[agents]
        agents = np.ascontiguousarray(agents, dtype=np.int64)
        library().refresh_target_q(ctypes.byref(self.struct), agents.ctypes.data, len(agents))

    def weights(self, agent: int) -> dict[str, NDArray[np.float32]]:
        return mlp_state_dict(self.sizes, self.params[agent])
