"""``jaxcal.io.load_visp_yaml``: ViSP ``vpPoseVector`` YAML (translation, then the theta-u rotation
vector) against poses built here with an independent Rodrigues formula."""

import numpy as np
import pytest

import jaxcal as jc


def _rodrigues(tu):
    """Rotation matrix of the rotation vector ``tu`` (axis times angle, rad), numpy only."""
    theta = np.linalg.norm(tu)
    if theta == 0.0:
        return np.eye(3)
    k = tu / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)


def _visp_block(v):
    """One pose as ViSP's ``vpArray2D::saveYAML`` writes a 6x1 ``vpPoseVector``."""
    return "rows: 6\ncols: 1\ndata:\n" + "".join(f"  - [{float(x)!r}]\n" for x in v)


@pytest.fixture
def truth():
    rng = np.random.default_rng(7)
    tu = rng.normal(size=(5, 3))
    tu[0] = 0.0  # identity rotation
    tu[1] = [1e-7, -2e-7, 3e-8]  # tiny angle (series branch)
    tu[2] = tu[2] / np.linalg.norm(tu[2]) * (np.pi - 1e-3)  # near a half turn
    t = rng.uniform(-0.5, 0.5, (5, 3))  # metres, as ViSP writes them
    T = np.tile(np.eye(4), (5, 1, 1))
    for i in range(5):
        T[i, :3, :3], T[i, :3, 3] = _rodrigues(tu[i]), t[i]
    return T, np.concatenate([t, tu], 1)


def test_one_file_per_pose_and_several_blocks_match_truth(tmp_path, truth):
    T, v = truth
    single = tmp_path / "pose_cPo_0.yaml"
    single.write_text(_visp_block(v[3]))
    ps = jc.io.load_visp_yaml(single)
    assert ps.T.shape == (1, 4, 4) and ps.unit == "m"
    np.testing.assert_allclose(ps.T[0], T[3], rtol=0, atol=1e-12)
    several = tmp_path / "poses.yaml"
    several.write_text("%YAML:1.0\n" + "".join(_visp_block(x) for x in v))
    ps = jc.io.load_visp_yaml(several, unit="mm")
    assert ps.T.shape == (5, 4, 4) and ps.unit == "mm"
    np.testing.assert_allclose(ps.T, T, rtol=0, atol=1e-12)


def test_bad_value_names_the_line(tmp_path, truth):
    _, v = truth
    text = _visp_block(v[2]).splitlines()
    text[5] = "  - [0.3x]"  # the third data row, line 6 of the file
    bad = tmp_path / "bad.yaml"
    bad.write_text("\n".join(text) + "\n")
    with pytest.raises(jc.io.PoseFileError, match=r"bad\.yaml: line 6: not a number: '0\.3x'"):
        jc.io.load_visp_yaml(bad)


def test_wrong_count_and_missing_file_are_refused(tmp_path):
    short = tmp_path / "short.yaml"
    short.write_text("data:\n  - [1.0]\n  - [2.0]\n")
    with pytest.raises(ValueError, match="blocks of 6 values .* got 2"):
        jc.io.load_visp_yaml(short)
    with pytest.raises(ValueError, match="no such file"):
        jc.io.load_visp_yaml(tmp_path / "absent.yaml")


def test_visp_flow_form_on_one_line(tmp_path):
    """``data: [[tx], [ty], [tz], [tux], [tuy], [tuz]]`` on one line, as the reader's docstring
    promises."""
    f = tmp_path / "flow.yaml"
    f.write_text(
        "rows: 6\ncols: 1\ndata: [[0.1], [-0.2], [0.3], [0.0], [0.0], "
        "[1.5707963267948966]]  # a quarter turn\n"
    )
    T = np.asarray(jc.io.load_visp_yaml(f).T)
    assert T.shape == (1, 4, 4)
    np.testing.assert_allclose(T[0, :3, 3], [0.1, -0.2, 0.3], atol=1e-15)
    np.testing.assert_allclose(T[0, :3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)
