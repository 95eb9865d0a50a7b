"""Shared fixtures of the suite.

Layout: ``make test`` runs everything not marked ``slow`` (CI; 6.6-9.0 min from a fresh clone
on 2 cores); the long statistical (Monte-Carlo coverage) and finite-difference gradient versions
of the same checks are ``@pytest.mark.slow`` and run by ``make test-slow``. Files run whole on
one worker (``--dist loadfile``), so module-scoped fixtures share compiled programs within a
file (the two workers share a persistent compilation cache made fresh for the run, see the
Makefile; compiled programs are dropped between files when the process's memory maps grow, see
below).
"""

from __future__ import annotations

import functools
import gc

import jax
import numpy as np
import pytest

import jaxcal as jc

# Every compiled XLA:CPU program maps ~1,600 memory regions (hand_eye-sized) and jax keeps them for
# the process's life; a worker that has compiled ~40 of them reaches Linux's vm.max_map_count
# (65,530) and dies in the next compile (a segfault or abort inside XLA, seen in CI). Between
# modules, and mid-module as a last resort, drop jax's compiled programs when the map count grows.
_MAPS_BETWEEN_MODULES, _MAPS_ANY_TEST = 30_000, 50_000


def _memory_maps() -> int:
    try:
        with open("/proc/self/maps", "rb") as f:
            return sum(1 for _ in f)
    except OSError:  # not Linux
        return 0


def _release_compiled_programs(limit: int) -> None:
    if _memory_maps() > limit:
        jax.clear_caches()
        gc.collect()


@pytest.fixture(autouse=True, scope="module")
def _bounded_memory_maps_per_module():
    yield
    _release_compiled_programs(_MAPS_BETWEEN_MODULES)


@pytest.fixture(autouse=True)
def _bounded_memory_maps_per_test():
    yield
    _release_compiled_programs(_MAPS_ANY_TEST)


@functools.cache
def _hand_eye_problem(
    seed: int, n_poses: int, rotation_deg: float, translation_mm: float, setup: str
):
    return jc.sim.hand_eye_problem(
        jax.random.PRNGKey(seed),
        n_poses=n_poses,
        setup=setup,
        rotation_noise=np.radians(rotation_deg),
        translation_noise=translation_mm,
        scale=1000.0,
    )


@pytest.fixture(scope="session")
def hand_eye_problem_mm():
    """``make(seed, n_poses, rotation_deg=0.1, translation_mm=0.5, setup="eye_in_hand")``: a
    simulated hand-eye problem in millimetres with ground truth (``jc.sim.hand_eye_problem``), built
    once per argument set and shared by the tests of a worker."""

    def make(
        seed: int,
        n_poses: int,
        rotation_deg: float = 0.1,
        translation_mm: float = 0.5,
        setup: str = "eye_in_hand",
    ):
        return _hand_eye_problem(seed, n_poses, rotation_deg, translation_mm, setup)

    return make
