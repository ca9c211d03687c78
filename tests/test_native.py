"""Building the C kernels: cached by source and compiler, a clear error without a compiler."""

from pathlib import Path

import pytest

from src import native


def test_builds_once_into_the_cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("DDQN_STABILITY_CACHE", str(tmp_path))
    lib = native.library.__wrapped__()  # the uncached function: build into the empty cache
    (built,) = tmp_path.glob("population-*.so")
    assert lib.random_bits is not None
    stamp = built.stat().st_mtime_ns
    native.library.__wrapped__()
    assert [p.name for p in tmp_path.iterdir()] == [built.name] and built.stat().st_mtime_ns == stamp


def test_a_missing_compiler_is_named(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    monkeypatch.setenv("DDQN_STABILITY_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "no-such-cc")
    with pytest.raises(RuntimeError, match="need a C compiler: 'no-such-cc' was not found"):
        native.library.__wrapped__()
    assert not list(tmp_path.glob("*.so"))  # nothing half-written


def test_a_failing_compile_shows_the_compiler_output(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    broken = tmp_path / "broken.c"
    broken.write_text("this is not C\n")
    monkeypatch.setattr(native, "SOURCE", broken)
    with pytest.raises(RuntimeError, match="compiling broken.c failed") as error:
        native._compile("cc", tmp_path / "cache" / "broken.so")
    assert "error" in str(error.value)
    assert not (tmp_path / "cache" / "broken.so").exists()
