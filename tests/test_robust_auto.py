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


def test_a_small_batch_gives_each_problem_its_single_call_answer(batch):
    # A batch of a few problems runs the single-problem program per problem (jaxcal/_compile.py):
    # the same answers, bit for bit, as separate calls (robust="auto" on the bad one too).
    prob, bad, auto, _ = batch
    G = np.asarray(prob.T_base_gripper)
    C_bad = np.asarray(prob.T_cam_target).copy()
    C_bad[2] = od.flipped(C_bad[2:3], bad[2:3])[0]
    for k in (0, 2):
        one = jc.hand_eye(G[k], C_bad[k])
        np.testing.assert_array_equal(np.asarray(one.X), np.asarray(auto.X)[k])
        np.testing.assert_array_equal(np.asarray(one.covariance), np.asarray(auto.covariance)[k])
        np.testing.assert_array_equal(np.asarray(one.outliers), np.asarray(auto.outliers)[k])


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
    for bad in (-1.0, 0.0, float("nan")):
        with pytest.raises(ValueError, match="robust_threshold must be positive and finite"):
            jc.solve_axxb(G, C, robust="huber", robust_threshold=bad)
        with pytest.raises(ValueError, match="robust_threshold must be positive and finite"):
            jc.hand_eye(G, C, robust="huber", robust_threshold=bad)


# --------------------------------------------------------------------------------------------
# Statistical acceptance (make test-slow): 200 cells x 20 poses, 0.1 deg / 0.5 mm camera noise
# --------------------------------------------------------------------------------------------

N_CELLS = 200


@pytest.fixture(scope="module")
def cells():
    prob = od.cells(11, N_CELLS, N_POSES)
    G, C = np.asarray(prob.T_base_gripper), np.asarray(prob.T_cam_target)
    bad = od.bad_stations(12, N_CELLS, N_POSES)
    data = {
        "clean": C,
        "flip": od.flipped(C, bad),
        "flip_inplane": od.flipped(C, bad, "inplane"),
        "student_t": od.student_t(13, C, bad),
    }
    return prob, G, bad, data


def _median_errors(r, prob):
    er, et = od.errors(r.X, prob.X)
    return float(np.median(er)), float(np.median(et))


@pytest.mark.slow
def test_statistics_over_200_cells(cells):
    prob, G, bad, data = cells
    clean_auto = jc.hand_eye(G, data["clean"])
    clean_plain = jc.hand_eye(G, data["clean"], robust=None)
    e_clean = _median_errors(clean_auto, prob)
    e_plain = _median_errors(clean_plain, prob)
    # Clean data: within 2 % of the non-robust answer (in fact identical for ~98 % of the cells).
    assert abs(e_clean[0] / e_plain[0] - 1) < 0.02 and abs(e_clean[1] / e_plain[1] - 1) < 0.02
    assert np.asarray(clean_auto.outliers).mean() < 0.002
    for kind in ("flip", "flip_inplane", "student_t"):
        auto = jc.hand_eye(G, data[kind])
        plain = jc.hand_eye(G, data[kind], robust=None)
        e_auto, e_bad = _median_errors(auto, prob), _median_errors(plain, prob)
        assert e_bad[0] > 2 * e_clean[0] and e_bad[1] > 2 * e_clean[1], (kind, e_bad)
        assert e_auto[0] < 2 * e_clean[0] and e_auto[1] < 2 * e_clean[1], (kind, e_auto, e_clean)
        out = np.asarray(auto.outliers)
        assert out[bad].mean() > 0.9, (kind, out[bad].mean())  # found
        assert out[~bad].mean() < 0.01, (kind, out[~bad].mean())  # few good poses taken


@pytest.mark.slow
def test_traced_default_keeps_the_non_robust_answer_and_marks_the_suspects(cells):
    prob, G, bad, data = cells
    G1, C1 = G[0], data["flip"][0]
    traced = jax.jit(lambda g, c: jc.hand_eye(g, c))(G1, C1)
    plain = jc.hand_eye(G1, C1, robust=None)
    np.testing.assert_allclose(np.asarray(traced.X), np.asarray(plain.X), atol=1e-9)
    np.testing.assert_array_equal(np.asarray(traced.outliers), bad[0])


@pytest.mark.slow
def test_solve_axxb_default_on_motions(cells):
    prob, G, bad, data = cells
    k = 1
    C = np.asarray(prob.T_cam_target)[k]
    Gk = G[k]
    # 10 disjoint motions (0-1, 2-3, ...); two of them see a flipped board.
    i, j = np.arange(0, N_POSES, 2), np.arange(1, N_POSES, 2)
    A = np.linalg.inv(Gk[i]) @ Gk[j]
    C_bad = C.copy()
    C_bad[[4, 10]] = od.flipped(C[[4, 10]], np.ones(2, bool))
    B = C_bad[i] @ np.linalg.inv(C_bad[j])
    auto = jc.solve_axxb(A, B)
    plain = jc.solve_axxb(A, B, robust=None)
    clean = jc.solve_axxb(A, C[i] @ np.linalg.inv(C[j]), robust=None)
    e_auto, e_plain = od.errors(auto.X, prob.X[k]), od.errors(plain.X, prob.X[k])
    e_clean = od.errors(clean.X, prob.X[k])
    assert e_plain[0] > 5 * e_clean[0], (e_plain, e_clean)
    assert e_auto[0] < 3 * e_clean[0] and e_auto[1] < 3 * e_clean[1], (e_auto, e_clean)
    np.testing.assert_array_equal(np.flatnonzero(np.asarray(auto.outliers)), [2, 5])


@pytest.mark.slow
@pytest.mark.parametrize("n_poses", [8, 20])
def test_clean_problems_are_seldom_flagged_also_with_few_poses(n_poses):
    # The screen studentizes each pose against the others (Student's t with the dof they have), so
    # 6 scales estimated from few poses do not make clean problems look suspect: the plain
    # standardized norm flagged 14 % of clean 8-pose problems and 1.5 % of 20-pose ones.
    prob = jc.sim.hand_eye_problem(
        jax.random.PRNGKey(n_poses),
        n_poses=n_poses,
        rotation_noise=np.radians(0.1),
        translation_noise=0.5,
        scale=1000.0,
        shape=(500,),
    )
    flags = jax.jit(lambda G, C: jc.hand_eye(G, C).outliers)(prob.T_base_gripper, prob.T_cam_target)
    assert np.asarray(flags).any(-1).mean() <= 0.004
