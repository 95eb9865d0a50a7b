"""`jaxcal calibrate hand-eye --images`: rendered images with ground truth, the real ChArUco set,
bad input."""

import json

import jax
import matplotlib
import numpy as np
import pytest
from shared_data import needs, shared_data, without_module

from jaxcal import io, vision
from jaxcal.cli._main import main
from jaxcal.lie import se3

cv2 = pytest.importorskip("cv2")

DATA = shared_data("rct_charuco")
SPEC = "charuco:7x5:36.195:18.256:DICT_6X6_250"  # mm, as the pose files below
TGT_M = vision.charuco(7, 5, 0.036195, 0.018256)  # the simulator's, in metres
# tests/test_vision_render.py's half-resolution camera: cheap to render, markers still ~4 px per bit
CAM = vision.Camera(
    np.array([[900.0, 0, 401.0], [0, 905.0, 298.0], [0, 0, 1]]), [-0.1, 0.1, 0.001, -0.001, 0.0]
)
SIZE = (800, 600)
# 16 stations, 24 corners each, intrinsics refined with k3 held: the same compiled programs as the
# real set's run below (16 images used), so the second test reuses the first one's compilation.
N = 16
REFINE = ("--refine-intrinsics", "--fix", "k3")


def _mm(T):
    T = np.array(T, float)
    T[..., :3, 3] *= 1000.0
    return T


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """An eye-in-hand cell of N stations: rendered PNGs, the pose CSV (mm), the camera file, and the
    true X, Y in mm."""
    d = tmp_path_factory.mktemp("rendered")
    cell = vision.hand_eye_cell(
        jax.random.PRNGKey(7), N, camera=CAM, target=TGT_M, image_size=SIZE, max_angle=0.4
    )
    # no supersampling: 0.15 s an image; OpenCV's corners stay within ~0.25 px RMS
    imgs = vision.render_images(
        CAM, TGT_M, cell.T_cam_target, SIZE, key=jax.random.PRNGKey(8), supersample=1
    )
    (d / "images").mkdir()
    for i, img in enumerate(imgs):
        cv2.imwrite(str(d / "images" / f"{i}.png"), img)
    # one more station whose image shows no target: listed, kept in the report, not in the fit
    cv2.imwrite(str(d / "images" / f"{N}.png"), np.full((SIZE[1], SIZE[0]), 128, np.uint8))
    G = _mm(cell.T_base_gripper)
    io.save_poses(d / "poses.csv", np.concatenate([G, G[:1]]))
    vision.save_camera(d / "camera.yaml", CAM, SIZE)
    return d, _mm(cell.X), _mm(cell.Y)


def _args(d, *extra):
    return [
        "calibrate",
        "hand-eye",
        "--robot",
        str(d / "poses.csv"),
        "--unit",
        "mm",
        "--images",
        str(d / "images"),
        "--target",
        SPEC,
        "--camera",
        str(d / "camera.yaml"),
        *extra,
    ]


def test_rendered_images_recover_X_within_3_sigma(rendered, tmp_path, capsys):
    d, X_true, Y_true = rendered
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    backend = matplotlib.get_backend()
    assert main(_args(d, *REFINE, "--json", str(out), "--plot", str(png))) == 0
    assert matplotlib.get_backend() == backend  # the plot does not switch the user's backend
    text = capsys.readouterr()
    assert (
        "X = T_gripper_cam" in text.out
        and "1-sigma translation (mm, own axes)" in text.out
        and "fx:" in text.out
    )
    assert f"{N}.png: no detection (not used)" in text.err and "warning" not in text.err
    res = json.loads(out.read_text())
    assert res["status"] == "ok" and res["setup"] == "eye_in_hand" and res["unit"] == "mm"
    assert (
        res["num_stations"] == N + 1 and res["num_used"] == N and res["per_image_rms_px"][N] is None
    )
    assert res["corners"] == [24] * N + [0] and res["rms_px"] < 0.5
    std = np.asarray(res["std"])
    z = np.asarray(se3.local(np.asarray(res["X"]), X_true)) / std[:6]
    assert np.all(np.abs(z) < 3), z
    z = np.asarray(se3.local(np.asarray(res["Y"]), Y_true)) / std[6:12]
    assert np.all(np.abs(z) < 3), z
    cam = np.concatenate([np.ravel(res["camera_matrix"])[[0, 4, 2, 5]], res["dist_coeffs"]])
    z = (cam - np.asarray(CAM.params))[:8] / std[12:20]
    assert np.all(np.abs(z) < 3), z
    assert std[20] == 0.0 and png.stat().st_size > 10_000


@needs(DATA, "real ChArUco set")
def test_real_set_eye_to_hand_refining_intrinsics(tmp_path, capsys):
    ds = vision.load_rct_charuco(DATA)
    T = ds.T_base_wrist.copy()
    T[:, :3, 3] *= 1000.0  # the set is in metres; the board spec below in mm
    io.save_poses(tmp_path / "poses.csv", T)
    vision.save_camera(tmp_path / "cam.yaml", vision.Camera(ds.K_calibrated), (1600, 1200))
    out, png = tmp_path / "r.json", tmp_path / "r.png"
    rc = main(
        [
            "calibrate",
            "hand-eye",
            "--robot",
            str(tmp_path / "poses.csv"),
            "--unit",
            "mm",
            "--images",
            str(DATA / "images"),
            "--target",
            "charuco:7x5:36.195:18.256:DICT_6X6_250",
            "--camera",
            str(tmp_path / "cam.yaml"),
            "--eye-to-hand",
            *REFINE,
            "--json",
            str(out),
            "--plot",
            str(png),
        ]
    )
    assert rc == 0
    text = capsys.readouterr()
    assert "2.png: partial detection, 4/24 corners" in text.err
    assert "X = T_base_cam" in text.out and "fx:" in text.out
    res = json.loads(out.read_text())
    assert res["status"] == "ok" and res["num_used"] == 16 and len(res["per_image_rms_px"]) == 16
    # without distortion the fixed-intrinsics fit leaves 2.7 px; refined, about 1.1 px (README)
    assert res["rms_px"] < 1.3, res["rms_px"]
    assert len(res["std"]) == 21 and res["std"][-1] == 0.0  # k3 held
    # the set's own guess of T_base_cam: (-19.6, 1278.4, 284.0) mm; OpenCV PARK (-31, 1269, 279) mm
    t = np.asarray(res["X"])[:3, 3]
    assert np.linalg.norm(t - [-19.6, 1278.4, 284.0]) < 20, t
    assert 0 < max(res["std"][3:6]) < 2.0
    assert png.stat().st_size > 10_000


def test_bad_input_is_a_clear_error(rendered, tmp_path, capsys):
    d = rendered[0]

    def err(argv):
        assert main(argv) == 1
        e = capsys.readouterr().err
        assert "Traceback" not in e
        return e

    args = _args(d)
    i = args.index("--images") + 1
    assert "not a directory" in err(args[:i] + [str(tmp_path / "nope")] + args[i + 1 :])
    assert "--camera" in err(_args(d)[:-2] + ["--camera", str(tmp_path / "none.yaml")])
    assert "target spec" in err(
        _args(d)[:-4] + ["--target", "charuco:7x5:1", "--camera", str(d / "camera.yaml")]
    )
    assert "--sensor cannot be used" in err(_args(d, "--sensor", str(d / "poses.csv")))
    assert "--method lm" in err(_args(d, "--method", "park"))
    # pose count != image count (detection runs first: the images' count is known then)
    short = tmp_path / "short.csv"
    io.save_poses(short, io.load_poses(d / "poses.csv").T[:-1])  # N poses, N + 1 images
    args = _args(d)
    args[args.index("--robot") + 1] = str(short)
    assert f"has {N} poses but {d / 'images'} has {N + 1} images" in err(args)
    # no detection at all
    blank = tmp_path / "blank"
    blank.mkdir()
    for k in range(3):
        cv2.imwrite(str(blank / f"{k}.png"), np.full((SIZE[1], SIZE[0]), 128, np.uint8))
    io.save_poses(tmp_path / "three.csv", io.load_poses(d / "poses.csv").T[:3])
    args = _args(d)
    args[args.index("--robot") + 1] = str(tmp_path / "three.csv")
    args[args.index("--images") + 1] = str(blank)
    assert "was not detected in any of the 3 images" in err(args)


def test_unit_mismatch_warning():
    from jaxcal.cli._calibrate_images import _unit_check

    G = np.tile(np.eye(4), (4, 1, 1))
    G[:, :3, 3] = [[0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]]  # metres
    C = G.copy()
    assert _unit_check(G, C, "m") is None
    C[:, :3, 3] *= 1000.0  # the board given in mm
    assert "same length unit" in _unit_check(G, C, "m")


def test_missing_opencv_is_a_clear_error(rendered, monkeypatch, capsys):
    without_module(monkeypatch, "cv2")
    assert main(_args(rendered[0])) == 1
    assert "pip install jaxcal[vision]" in capsys.readouterr().err
