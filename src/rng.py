"""Counter-based random numbers: a value depends only on (seed, stream, counter, index).

An agent's random streams therefore do not depend on which population it trains in.
A 64-bit splitmix finaliser turns (seed, stream, counter) into a per-agent key; a
32-bit mixer (Wellons' lowbias32) turns key + index into the values.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
from numpy.typing import NDArray

_GOLDEN64 = np.uint64(0x9E3779B97F4A7C15)
_GOLDEN32 = np.uint32(0x9E3779B9)


class Stream(IntEnum):
    """The random sources of one agent; each gets its own stream."""

    INIT = 1
    EXPLORE = 2
    SAMPLE = 3
    RESET = 4


def _splitmix64(x: NDArray[np.uint64]) -> NDArray[np.uint64]:
    x = x + _GOLDEN64
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def _lowbias32(x: NDArray[np.uint32]) -> NDArray[np.uint32]:
    x = x ^ (x >> np.uint32(16))
    x = x * np.uint32(0x7FEB352D)
    x = x ^ (x >> np.uint32(15))
    x = x * np.uint32(0x846CA68B)
    return x ^ (x >> np.uint32(16))


def random_bits(seeds: NDArray[np.uint64], stream: Stream, counters: NDArray | int, size: int) -> NDArray[np.uint32]:
    """Uniform 32-bit integers of shape ``[len(seeds), size]``; row i depends only on seeds[i] and counters[i]."""
    key = _splitmix64(_splitmix64(seeds ^ np.uint64(int(stream) << 56)) ^ np.asarray(counters, dtype=np.uint64))
    index = np.arange(size, dtype=np.uint32) * _GOLDEN32
    return _lowbias32(key.astype(np.uint32)[:, None] + index[None, :])


def uniform(seeds: NDArray[np.uint64], stream: Stream, counters: NDArray | int, size: int) -> NDArray[np.float64]:
    """Uniform floats in [0, 1) of shape ``[len(seeds), size]``."""
    return random_bits(seeds, stream, counters, size) * 2.0**-32


def integers(bits: NDArray[np.uint32], high: NDArray[np.int64]) -> NDArray[np.int64]:
    """Map 32-bit integers to [0, high) per row (multiply-shift, no modulo bias beyond 2^-32)."""
    return ((bits.astype(np.uint64) * high.astype(np.uint64)[:, None]) >> np.uint64(32)).astype(np.int64)
