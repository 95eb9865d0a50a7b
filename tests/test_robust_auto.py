"""robust="auto", hand_eye's default (issue 14): clean data keep the non-robust answer exactly,
20 % bad camera poses (a board read flipped, Student-t errors) are found and down-weighted.

The fast tests share two compiled programs (one batch of 4 problems solved without a loss, then
the flagged subset with the Cauchy loss); the statistical acceptance over 200 cells is ``slow``.
"""

from __future__ import annotations

import jax
import numpy as np
import outlier_data as od
import pytest

import jaxcal as jc

N_POSES = 20


@pytest.fixture(scope="module")
def batch():
    """4 problems: two clean, one with 4 flipped boards, one with 4 Student-t poses."""
    prob = od.cells(21, 4, N_POSES)
    G, C = np.asarray(prob.T_base_gripper), np.asarray(prob.T_cam_target)
    bad = od.bad_stations(22, 4, N_POSES)
    bad[:2] = False
    C_bad = C.copy()
    C_bad[2] = od.flipped(C[2:3], bad[2:3])[0]
    C_bad[3] = od.student_t(23, C[3:4], bad[3:4], scale=8.0)[0]
    auto = jc.hand_eye(G, C_bad)
    plain = jc.hand_eye(G, C_bad, robust=None)
    return prob, bad, auto, plain


def _one(r, k):
    return jax.tree_util.tree_map(lambda a: a[k], r)


def test_clean_problems_keep_the_non_robust_answer_exactly(batch):
    _, _, auto, plain = batch
    np.testing.assert_array_equal(np.asarray(auto.X)[:2], np.asarray(plain.X)[:2])
    np.testing.assert_array_equal(np.asarray(auto.covariance)[:2], np.asarray(plain.covariance)[:2])
    assert not np.asarray(auto.outliers)[:2].any()
    assert not np.asarray(plain.outliers).any()  # robust=None reports nothing


def test_bad_poses_are_found_and_the_answer_recovers(batch):
    prob, bad, auto, plain = batch
    er_a, et_a = od.errors(auto.X, prob.X)
    er_p, et_p = od.errors(plain.X, prob.X)
    # Clean problems' error level (0.1 deg / 0.5 mm noise, 20 poses): the bad ones get back to it.
    ref_r, ref_t = max(er_a[:2].max(), 0.05), max(et_a[:2].max(), 0.5)
    for k in (2, 3):
        assert er_p[k] > 3 * ref_r or et_p[k] > 3 * ref_t, (k, er_p[k], et_p[k])  # they matter
        assert er_a[k] < 2 * ref_r and et_a[k] < 2 * ref_t, (k, er_a[k], et_a[k], ref_r, ref_t)
    out = np.asarray(auto.outliers)
    assert out.shape == (4, N_POSES)
    np.testing.assert_array_equal(out[2], bad[2])  # flipped boards: every one, nothing else
    assert out[3][bad[3]].sum() >= 3 and not out[3][~bad[3]].any()
    assert np.all(np.asarray(auto.ok))


def test_summary_lists_the_down_weighted_poses(batch):
    _, bad, auto, plain = batch
    text = _one(auto, 2).summary()
    idx = np.flatnonzero(bad[2])
    line = f"outliers: {idx.size} of {N_POSES} poses down-weighted (" + ", ".join(
        f"#{i}" for i in idx
    )
    assert line + ")" in text, text
    assert "outliers:" not in _one(auto, 0).summary()
    assert "outliers:" not in _one(plain, 2).summary()
    assert "outliers: 2 of 4 problems" in auto.summary()


def test_options():
    G, C = np.eye(4)[None].repeat(3, 0), np.eye(4)[None].repeat(3, 0)
    with pytest.raises(ValueError, match="robust must be None or one of"):
        jc.hand_eye(G, C, robust="tukey")
    with pytest.raises(ValueError, match="robust must be None or one of"):
        jc.solve_axxb(G, C, robust="auto-ish")
