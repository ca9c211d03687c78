"""The C kernels of ``population.c`` (the native engine), compiled for this machine on first use and loaded with ctypes.

The shared library is cached under ``$DDQN_STABILITY_CACHE`` (default ``~/.cache/ddqn-stability``),
named by a hash of the source, the compiler and its flags, so an edit or another machine
builds anew. The compiler is ``$CC`` (default ``cc``); it builds for this CPU
(``-march=native``, else ``-mcpu=native`` as clang on arm64 wants, else generic).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
from functools import cache
from pathlib import Path

SOURCE = Path(__file__).with_name("population.c")
FLAGS = ("-O3", "-fno-math-errno", "-fPIC", "-shared")
# DDQN_STABILITY_BUILD=native (the default): tuned for this CPU (the first flag the compiler accepts), with the
# compiler's default FP contraction (fused multiply-adds), so results are bit-identical per CPU model.
# portable: the architecture's baseline instructions and no contraction, so results are the same on any
# CPU of the architecture (measured slower: README).
CPU_FLAGS = {
    "native": (("-march=native",), ("-mcpu=native",), ()),
    "portable": (("-ffp-contract=off",),),
}


def build_mode() -> str:
    mode = os.environ.get("DDQN_STABILITY_BUILD", "native")
    if mode not in CPU_FLAGS:
        raise RuntimeError(f"DDQN_STABILITY_BUILD must be one of {', '.join(CPU_FLAGS)}, got {mode!r}")
    return mode


@cache
def build_identity() -> str:
    """What the kernels' numbers depend on besides the config: the build mode, the compiler and, for a native
    build, the CPU model. Recorded on every run and part of each job's identity, so that a sweep resumed on
    another machine never mixes results of different builds."""
    compiler = os.environ.get("CC", "cc")
    try:
        version = subprocess.run([compiler, "--version"], capture_output=True, text=True).stdout.split("\n")[0]
    except FileNotFoundError:
        version = compiler
    parts = [build_mode(), version.strip(), platform.machine()]
    if build_mode() == "native":
        parts.append(cpu_model())
    return " | ".join(parts)


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("model name", "Model")):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


_i64, _f64 = ctypes.c_int64, ctypes.c_double
_p = ctypes.c_void_p


class Population(ctypes.Structure):
    """Mirror of ``Population`` in population.c: sizes, then pointers to numpy arrays, then this step's inputs."""

    _fields_ = [
        *((name, _i64) for name in ("n_layers", "n_params", "n_units", "obs_size", "n_actions", "capacity_max")),
        *((name, _i64) for name in ("transition", "episodes")),
        *((name, _p) for name in ("sizes", "seeds", "params", "target", "adam_m", "adam_v", "adam_t", "lr", "gamma")),
        *((name, _p) for name in ("capacity", "batch_size", "fit_batch_size", "truncation_as_terminal", "double_q")),
        *((name, _p) for name in ("huber", "chunk_targets", "schedule")),
        *((name, _p) for name in ("memory", "write", "stored", "learning", "episode")),
        *((name, _p) for name in ("ep_return", "ep_length", "ep_max_q", "ep_loss", "ep_grad_steps")),
        ("running", _p),
        ("n_running", _i64),
        ("step", _i64),
        *((name, _p) for name in ("obs", "next_obs", "reward", "terminated", "truncated", "reset_step")),
        *((name, _p) for name in ("actions", "max_q")),
        ("boltzmann", _i64),
        ("with_replacement", _i64),
        *((name, _f64) for name in ("beta1", "beta2", "adam_eps")),
        ("batch_max", _i64),
        ("scratch", _p),  # sized by the kernels (scratch_floats), so set once the rest is
    ]
    ARRAYS = frozenset(name for name, kind in _fields_ if kind is _p) - {"scratch"}  # each a numpy array's data


def cache_dir() -> Path:
    return Path(os.environ.get("DDQN_STABILITY_CACHE", Path.home() / ".cache" / "ddqn-stability"))


def _compile(compiler: str, target: Path) -> None:
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
        built = Path(tmp) / target.name
        for cpu in CPU_FLAGS[build_mode()]:
            command = [compiler, *FLAGS, *cpu, "-o", str(built), str(SOURCE), "-lm"]
            try:
                subprocess.run(command, check=True, capture_output=True, text=True)
                break
            except FileNotFoundError:
                raise RuntimeError(
                    f"the training kernels need a C compiler: {compiler!r} was not found; install gcc or clang, "
                    "or set CC to one"
                ) from None
            except subprocess.CalledProcessError as error:
                failure = f"compiling {SOURCE.name} failed ({' '.join(command)}):\n{error.stderr}"
        else:
            raise RuntimeError(failure)
        os.replace(built, target)  # atomic: processes compiling at once all load a complete library


@cache
def library() -> ctypes.CDLL:
    """The compiled kernels, built first if this source, compiler and machine have no library yet."""
    compiler = os.environ.get("CC", "cc")
    resolved = shutil.which(compiler) or compiler
    key = hashlib.sha256(
        "\0".join([SOURCE.read_text(), resolved, *FLAGS, build_mode(), platform.machine(), platform.node()]).encode()
    ).hexdigest()[:16]
    target = cache_dir() / f"population-{key}.so"
    if not target.exists():
        _compile(compiler, target)
    lib = ctypes.CDLL(str(target))
    population = ctypes.POINTER(Population)
    lib.act.argtypes = [population]
    lib.remember_and_learn.argtypes = [population]
    lib.refresh_target_q.argtypes = [population, _p, _i64]
    lib.scratch_floats.argtypes = [population]
    lib.scratch_floats.restype = _i64
    lib.random_bits.argtypes = [_p, _i64, _i64, _p, _i64, _p]
    lib.sample_slots.argtypes = [ctypes.c_uint64, _i64, _i64, _i64, _i64, _p, _p, _p]
    lib.mse_gradient.argtypes = [_p, _i64, _p, _p, _p, _p, _p, _i64, _p]
    lib.mse_gradient.restype = _f64
    for name in ("act", "remember_and_learn", "refresh_target_q", "random_bits", "sample_slots"):
        getattr(lib, name).restype = None
    lib.population_layout.argtypes = [_p]
    lib.population_layout.restype = _i64
    check_layout(lib)
    return lib


def check_layout(lib: ctypes.CDLL) -> None:
    """Raise if the ctypes mirror ``Population`` does not match the C struct field for field (size and offsets):
    a mismatch would let the kernels read and write the wrong memory."""
    out = (_i64 * (len(Population._fields_) + 2))()
    count = lib.population_layout(out)
    expected = [ctypes.sizeof(Population), *(getattr(Population, name).offset for name, _ in Population._fields_)]
    if count != len(expected):
        raise RuntimeError(f"population.c's Population has {count - 1} fields, its mirror {len(expected) - 1}")
    names = ["the struct's size", *(f"field {name}" for name, _ in Population._fields_)]
    order = [*range(1, count), 0]  # the first field that moved says more than the size
    for name, c, mirror in ((names[k], out[k], expected[k]) for k in order):
        if c != mirror:
            raise RuntimeError(f"population.c and kernels.py disagree on {name}: {c} in C, {mirror} in Python")
