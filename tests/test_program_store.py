"""jaxcal._program_store: compiled programs kept on disk are loaded by a new caller instead of
traced and compiled, give the same results, and a broken file only costs a compile."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcal import _program_store


def _scaled_sum(x, cfg, y):
    return {"sum": x * cfg[0] + y, "norm": jnp.linalg.norm(x)}


_jitted = jax.jit(_scaled_sum, static_argnames="cfg")


class _NoLowering:
    """A jitted function that must not be traced: the program has to come from the disk."""

    def lower(self, *args, **kwargs):
        raise AssertionError("traced and compiled although the program was on disk")


@pytest.fixture
def store_dir(tmp_path, monkeypatch):
    monkeypatch.setattr(_program_store, "directory", lambda: tmp_path)
    return tmp_path


def test_second_caller_loads_the_program_instead_of_compiling(store_dir):
    x, y = np.arange(3.0), np.ones(3)
    expected = _jitted(x, (2.0,), y)
    first = _program_store.StoredProgram(_jitted, "test._scaled_sum", ("cfg",))
    out = first(x, (2.0,), y)  # static by position, as jax.jit allows
    files = list(store_dir.glob("*.program"))
    assert len(files) == 1
    np.testing.assert_array_equal(out["sum"], expected["sum"])

    # A new process' view: nothing in memory, a jitted function that refuses to trace.
    second = _program_store.StoredProgram(_jitted, "test._scaled_sum", ("cfg",))
    second._jitted = _NoLowering()
    again = second(x, (2.0,), y)
    np.testing.assert_array_equal(again["sum"], expected["sum"])
    assert float(again["norm"]) == pytest.approx(float(np.linalg.norm(x)))
    # Another static option or shape is another program (traced: here it must raise).
    with pytest.raises(AssertionError, match="traced"):
        second(x, (3.0,), y)
    with pytest.raises(AssertionError, match="traced"):
        second(np.arange(4.0), (2.0,), np.ones(4))


def test_a_corrupt_file_is_recompiled_and_replaced(store_dir):
    x, y = np.arange(3.0), np.ones(3)
    _program_store.StoredProgram(_jitted, "test._scaled_sum", ("cfg",))(x, (2.0,), y)
    (path,) = store_dir.glob("*.program")
    path.write_bytes(path.read_bytes()[:100])  # a write cut short
    out = _program_store.StoredProgram(_jitted, "test._scaled_sum", ("cfg",))(x, (2.0,), y)
    np.testing.assert_array_equal(out["sum"], x * 2.0 + y)
    reloaded = _program_store.StoredProgram(_jitted, "test._scaled_sum", ("cfg",))
    reloaded._jitted = _NoLowering()
    np.testing.assert_array_equal(reloaded(x, (2.0,), y)["sum"], x * 2.0 + y)


def test_off_with_the_environment_variable(monkeypatch):
    _program_store.directory.cache_clear()
    monkeypatch.setenv("JAXCAL_NO_CACHE", "1")
    try:
        assert _program_store.directory() is None
        monkeypatch.setenv("JAXCAL_NO_CACHE", "0")
        monkeypatch.setenv("XDG_CACHE_HOME", "/some/where")
        _program_store.directory.cache_clear()
        assert str(_program_store.directory()) == "/some/where/jaxcal/programs"
    finally:
        _program_store.directory.cache_clear()
