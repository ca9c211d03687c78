"""Building the C kernels: cached by source and compiler, a clear error without a compiler."""

import ctypes
import os
import subprocess
import sys
from pathlib import Path

import pytest

from src.engine import kernels


def test_builds_once_into_the_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("DDQN_STABILITY_CACHE", str(tmp_path))
    lib = kernels.library.__wrapped__()  # the uncached function: build into the empty cache
    (built,) = tmp_path.glob("population-*.so")
    assert lib.random_bits is not None
    stamp = built.stat().st_mtime_ns
    kernels.library.__wrapped__()
    assert [p.name for p in tmp_path.iterdir()] == [built.name] and built.stat().st_mtime_ns == stamp


def test_a_missing_compiler_is_named(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("DDQN_STABILITY_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-cc")
    with pytest.raises(RuntimeError, match="need a C compiler: 'no-such-cc' was not found"):
        kernels.library.__wrapped__()
    assert not list(tmp_path.glob("*.so"))  # nothing half-written


def test_a_failing_compile_shows_the_compiler_output(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    broken = tmp_path / "broken.c"
    broken.write_text("this is not C\n")
    monkeypatch.setattr(kernels, "SOURCE", broken)
    with pytest.raises(RuntimeError, match="compiling broken.c failed") as error:
        kernels._compile("cc", tmp_path / "cache" / "broken.so")
    assert "error" in str(error.value)
    assert not (tmp_path / "cache" / "broken.so").exists()


def test_the_struct_mirror_is_checked_field_by_field(monkeypatch: pytest.MonkeyPatch):
    lib = kernels.library()
    kernels.check_layout(lib)  # the real mirror matches
    fields = list(kernels.Population._fields_)
    fields[0] = ("n_layers", ctypes.c_int64 * 2)  # a wider first field shifts every offset after it

    class Shifted(ctypes.Structure):
        _fields_ = fields

    monkeypatch.setattr(kernels, "Population", Shifted)
    with pytest.raises(RuntimeError, match="disagree on field n_params: 8 in C, 16 in Python"):
        kernels.check_layout(lib)

    class Short(ctypes.Structure):
        _fields_ = fields[:-1]

    monkeypatch.setattr(kernels, "Population", Short)
    with pytest.raises(RuntimeError, match="has 53 fields, its mirror 52"):
        kernels.check_layout(lib)


@pytest.mark.slow
def test_the_portable_build_passes_the_kernel_tests():
    """A 16-float value is one AVX-512 vector, two AVX ones or, in the portable build, four SSE ones: the portable
    build's kernels pass the gradient, member-alone and Keras-reference tests too, whatever CPU runs them."""
    selected = "gradient_matches_autograd or member_equals_the_agent_trained_alone or keras_reference"
    command = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-k", selected,
               "tests/test_population.py", "tests/test_engines.py"]  # fmt: skip
    env = {**os.environ, "DDQN_STABILITY_BUILD": "portable"}
    run = subprocess.run(command, cwd=Path(__file__).parents[1], env=env, capture_output=True, text=True)
    assert run.returncode == 0 and " passed" in run.stdout and "failed" not in run.stdout, run.stdout[-3000:]
