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
    """The program store in ``tmp_path``, JAX's persistent cache in an empty folder beside it and
    no executable in memory: a new process' view. Otherwise an executable compiled earlier from a
    persistent-cache hit (a developer's cache kept between runs, or the other test worker's
    compile in the cache ``make test`` shares) would be served, and the store rightly refuses
    those (they serialize without their kernels)."""
    from jax._src import compilation_cache

    monkeypatch.setattr(_program_store, "directory", lambda: tmp_path)
    before = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "jax"))
    compilation_cache.reset_cache()
    jax.clear_caches()
    yield tmp_path
    jax.config.update("jax_compilation_cache_dir", before)
    compilation_cache.reset_cache()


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


def test_a_program_that_fails_as_loaded_back_is_not_stored(store_dir, monkeypatch):
    # What an executable JAX served from its cache does once serialized ("Function ... not
    # found" when run in the next process): the store runs the loaded-back program before keeping
    # it, so the next process compiles instead of failing.
    from jax.experimental import serialize_executable

    def broken(*args, **kwargs):
        def run(*a, **k):
            raise RuntimeError("NOT_FOUND: Function reduce_sqrt_fusion not found")

        return run

    monkeypatch.setattr(serialize_executable, "deserialize_and_load", broken)
    x, y = np.arange(3.0), np.ones(3)
    out = _program_store.StoredProgram(_jitted, "test._scaled_sum", ("cfg",))(x, (2.0,), y)
    np.testing.assert_array_equal(out["sum"], x * 2.0 + y)
    assert not list(store_dir.glob("*.program"))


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


_PROGRAM = """
import numpy as np, jax, jax.numpy as jnp
import jaxcal  # turns on JAX's persistent cache in $XDG_CACHE_HOME/jaxcal
from jaxcal import _program_store

def f(x, cfg):
    return jnp.cumsum(jnp.sin(x) * cfg + jnp.arange(x.shape[0]))

p = _program_store.StoredProgram(jax.jit(f, static_argnames="cfg"), "test.cumsum", ("cfg",))
x = np.linspace(0.0, 1.0, 50)
print(float(np.abs(np.asarray(p(x, cfg=2.0)) - np.cumsum(np.sin(x) * 2.0 + np.arange(50))).max()))
"""


def test_programs_served_by_jax_cache_are_not_stored(tmp_path):
    # An executable JAX loaded from its persistent cache re-serializes without its kernels; stored,
    # the next process failed ("Function pad_bitcast_fusion not found"). Three processes: compile
    # and store; store gone, JAX's cache serves the compile (nothing must be stored); run again.
    import os
    import shutil
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "JAXCAL_NO_CACHE"}
    env["XDG_CACHE_HOME"] = str(tmp_path)
    programs = tmp_path / "jaxcal" / "programs"

    def run():
        out = subprocess.run(
            [sys.executable, "-c", _PROGRAM], env=env, capture_output=True, text=True, timeout=300
        )
        assert out.returncode == 0, out.stderr[-2000:]
        assert float(out.stdout.split()[-1]) < 1e-9

    run()
    assert len(list(programs.glob("*.program"))) == 1
    shutil.rmtree(programs)
    run()
    assert not list(programs.glob("*.program"))
    run()


_LAPACK_PROGRAM = """
import numpy as np, jax, jax.numpy as jnp
import jaxcal
from jaxcal import _program_store

lowered = []
jitted = jax.jit(lambda M, cfg: jnp.linalg.svd(M * cfg, compute_uv=False), static_argnames="cfg")
class Counting:
    def lower(self, *a, **k):
        lowered.append(1)
        return jitted.lower(*a, **k)
p = _program_store.StoredProgram(jitted, "test.svd", ("cfg",))
p._jitted = Counting()
M = np.arange(9.0).reshape(3, 3) + np.eye(3)
err = np.abs(np.asarray(p(M, cfg=2.0)) - np.linalg.svd(2.0 * M, compute_uv=False)).max()
print(len(lowered), float(err))
"""


def test_a_program_calling_lapack_runs_when_loaded_by_a_new_process(tmp_path):
    # jaxlib sets up its CPU LAPACK kernels while lowering a program that calls one; a program
    # loaded from the store is never lowered, and its SVD segfaulted in the second process
    # (solve_axbycz, a second run). Two processes: compile and store; load and run.
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "JAXCAL_NO_CACHE"}
    env["XDG_CACHE_HOME"] = str(tmp_path)

    def run():
        out = subprocess.run(
            [sys.executable, "-c", _LAPACK_PROGRAM],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert out.returncode == 0, (out.returncode, out.stderr[-2000:])
        n_lowered, err = out.stdout.split()[-2:]
        assert float(err) < 1e-12
        return int(n_lowered)

    assert run() == 1  # compiled (and stored)
    assert len(list((tmp_path / "jaxcal" / "programs").glob("*.program"))) == 1
    assert run() == 0  # loaded from the store, not lowered, and it ran


@pytest.mark.slow  # ~10 s: compiles the robot-world program
def test_robot_world_programs_are_stored(store_dir):
    """AX=YB keeps its single-problem programs on disk too (a second CLI run); AXB=YCZ's go the
    same way (the same jit_by_size with a name)."""
    import jaxcal as jc
    from jaxcal.handeye import _axyb

    cell = jc.sim.robot_world_cell(jax.random.PRNGKey(2), 8)
    stored = _axyb._run.stored
    # An earlier test in this worker may hold the program in memory: then nothing is written.
    stored._programs.clear()
    first = jc.robot_world_hand_eye(cell.T_base_gripper, cell.T_cam_world)
    stored._programs.clear()  # a new process' view: nothing in memory, no tracing allowed
    jitted, stored._jitted = stored._jitted, _NoLowering()
    try:
        again = jc.robot_world_hand_eye(cell.T_base_gripper, cell.T_cam_world)
    finally:
        stored._jitted = jitted
    np.testing.assert_array_equal(np.asarray(again.X), np.asarray(first.X))
    assert len(list(store_dir.glob("*.program"))) == 1
