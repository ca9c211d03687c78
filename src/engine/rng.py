"""Counter-based random numbers: a value depends only on (seed, stream, counter, index).

An agent's random streams therefore do not depend on which population it trains in. The generator is
Philox4x32-10 (Salmon et al., SC'11), a keyed bijection of 128-bit blocks: the key is the 64-bit seed, the
input block is (index // 4, counter low, counter high, stream), and value number index is word index % 4 of its
output. Distinct (stream, counter, index // 4) of one seed are distinct blocks, so an agent's draws never share
an output word, and different seeds are different permutations: no stream is a window onto another. This is
the generator of ``population.c``, in numpy, so both engines draw the same numbers (tests/test_engines.py
checks it against the C one, and against Random123's known answers).
"""

from __future__ import annotations

from collections.abc import Callable
from enum import IntEnum

import numpy as np
from numpy.typing import ArrayLike, NDArray


class Stream(IntEnum):
    """The random sources of one agent; each gets its own stream (numbered as in population.c, which draws 2 and 3)."""

    INIT = 1
    EXPLORE = 2
    SAMPLE = 3
    RESET = 4
    ENV = 5  # an env library's own generator seed (EnvPool's), which then draws the start states


WORD = np.uint64(0xFFFFFFFF)
# One (seed, stream, counter): the Philox key and the block's words besides the index; indexable like an array.
KEY = np.dtype([(name, np.uint32) for name in ("key0", "key1", "low", "high", "stream")])


def philox4x32(counter: tuple[ArrayLike, ...], key: tuple[ArrayLike, ArrayLike]) -> tuple[NDArray[np.uint32], ...]:
    """Philox4x32-10 of the blocks ``counter`` (four words) under ``key`` (two words), broadcast: four words."""
    c0, c1, c2, c3 = (np.asarray(c, dtype=np.uint64) for c in counter)
    k0, k1 = (np.asarray(k, dtype=np.uint64) for k in key)
    for _ in range(10):
        p0, p1 = np.uint64(0xD2511F53) * c0, np.uint64(0xCD9E8D57) * c2
        c0, c1, c2, c3 = (p1 >> np.uint64(32)) ^ c1 ^ k0, p1 & WORD, (p0 >> np.uint64(32)) ^ c3 ^ k1, p0 & WORD
        k0, k1 = (k0 + np.uint64(0x9E3779B9)) & WORD, (k1 + np.uint64(0xBB67AE85)) & WORD
    return tuple(c.astype(np.uint32) for c in (c0, c1, c2, c3))


def stream_keys(seeds: ArrayLike, stream: int, counters: ArrayLike) -> NDArray[np.void]:
    """The stream of each (seed, stream, counter), as a ``KEY`` record."""
    seeds = np.atleast_1d(np.asarray(seeds, dtype=np.uint64))
    counters = np.broadcast_to(np.asarray(counters, dtype=np.int64).astype(np.uint64), seeds.shape)
    keys = np.empty(seeds.shape, dtype=KEY)
    keys["key0"], keys["key1"] = seeds & WORD, seeds >> np.uint64(32)
    keys["low"], keys["high"], keys["stream"] = counters & WORD, counters >> np.uint64(32), int(stream)
    return keys


def bits(keys: NDArray[np.void], index: ArrayLike) -> NDArray[np.uint32]:
    """Number ``index`` (< 2^32) of each stream: word index % 4 of Philox4x32-10 of (index // 4, counter, stream)
    (broadcast)."""
    index = np.asarray(index, dtype=np.uint64)
    block = (index >> np.uint64(2), keys["low"], keys["high"], keys["stream"])
    words = philox4x32(block, (keys["key0"], keys["key1"]))
    return np.choose((index & np.uint64(3)).astype(np.intp), words)


def stream_bits(keys: NDArray[np.void], size: int) -> NDArray[np.uint32]:
    """Numbers 0 to size - 1 of each stream, shape ``[*keys.shape, size]``: each block computed once."""
    key = {name: keys[name][..., None] for name in KEY.names}
    block = (np.arange((size + 3) // 4, dtype=np.uint64), key["low"], key["high"], key["stream"])
    words = np.broadcast_arrays(*philox4x32(block, (key["key0"], key["key1"])))
    return np.stack(words, axis=-1).reshape(*keys.shape, -1)[..., :size]


def scaled(bits: NDArray[np.uint32], high: ArrayLike) -> NDArray[np.int64]:
    """Integers in [0, high) from 32 random bits: multiply-shift, bias at most 2^-32."""
    return (bits.astype(np.uint64) * np.asarray(high, dtype=np.uint64) >> np.uint64(32)).astype(np.int64)


def below(keys: NDArray[np.void], index: ArrayLike, high: ArrayLike) -> NDArray[np.int64]:
    """Integers in [0, high) from number ``index`` of each stream."""
    return scaled(bits(keys, index), high)


def unit_floats(keys: NDArray[np.void], index: ArrayLike) -> NDArray[np.float64]:
    """Floats in [0, 1)."""
    return bits(keys, index) * 2.0**-32


def random_bits(seeds: NDArray[np.uint64], stream: int, counters: NDArray | int, size: int) -> NDArray[np.uint32]:
    """Uniform 32-bit integers of shape ``[len(seeds), size]``; row i depends only on seeds[i] and counters[i]."""
    return stream_bits(stream_keys(seeds, stream, counters), size)


RandomBits = Callable[[NDArray[np.uint64], int, NDArray | int, int], NDArray[np.uint32]]  # as random_bits


def uniform(
    seeds: NDArray[np.uint64], stream: int, counters: NDArray | int, size: int, draw_bits: RandomBits = random_bits
) -> NDArray[np.float64]:
    """Uniform floats in [0, 1) of shape ``[len(seeds), size]``, from ``draw_bits``."""
    return draw_bits(seeds, stream, counters, size) * 2.0**-32


def sample_slots(
    seeds: ArrayLike, step: int, capacity: ArrayLike, batch: ArrayLike, with_replacement: bool
) -> NDArray[np.int64]:
    """Each agent's minibatch at a step, as population.c draws it: ``batch[i]`` uniform slots of its full memory
    (``capacity[i]`` slots), with replacement or without (partial Fisher-Yates). Shape [agents, max(batch)];
    row i holds its draws in its first batch[i] entries (the rest is 0)."""
    keys = stream_keys(seeds, Stream.SAMPLE, step)
    capacity = np.broadcast_to(np.asarray(capacity, dtype=np.int64), keys.shape)
    batch = np.broadcast_to(np.asarray(batch, dtype=np.int64), keys.shape)
    if (capacity < 1).any() or (batch < 0).any() or (not with_replacement and (batch > capacity).any()):
        raise ValueError(
            f"cannot draw {batch} slots from {capacity} {'with' if with_replacement else 'without'} replacement"
        )
    width = int(batch.max(initial=0))
    draws = stream_bits(keys, width)
    if with_replacement:
        return np.where(np.arange(width)[None, :] < batch[:, None], scaled(draws, capacity[:, None]), 0)
    permutation = np.tile(np.arange(int(capacity.max())), (len(keys), 1))
    slots = np.zeros((len(keys), width), dtype=np.int64)
    for s in range(width):
        rows = np.flatnonzero(s < batch)
        j = s + scaled(draws[rows, s], capacity[rows] - s)
        swap = permutation[rows, s].copy()
        permutation[rows, s] = permutation[rows, j]
        permutation[rows, j] = swap
        slots[rows, s] = permutation[rows, s]
    return slots
