"""Shared fixtures of the suite.

Layout: ``make test`` runs everything not marked ``slow`` (CI, ~10 minutes on 2 cores); the long
statistical (Monte-Carlo coverage) and finite-difference gradient versions of the same checks are
``@pytest.mark.slow`` and run by ``make test-slow``. Files run whole on one worker
(``--dist loadfile``), so module-scoped fixtures share compiled programs within a file, and JAX's
persistent compilation cache (enabled by ``import jaxcal``) shares them between workers.
"""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

import jaxcal as jc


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
