"""`jaxcal calibrate camera` and camera files."""

import json

import numpy as np
import pytest
from shared_data import needs, shared_data

from jaxcal import vision
from jaxcal.cli._main import main

DATA = shared_data("rct_charuco")
CAM = vision.default_camera()


@pytest.mark.parametrize("suffix", [".yaml", ".json"])
def test_camera_file_round_trip(tmp_path, suffix):
    path = vision.save_camera(tmp_path / f"cam{suffix}", CAM, (1600, 1200))
    cam, size = vision.load_camera(path)
    np.testing.assert_allclose(np.asarray(cam.params), np.asarray(CAM.params), rtol=1e-15)
    assert size == (1600, 1200)


def test_opencv_filestorage_and_rct_intrinsics(tmp_path):
    cv2 = pytest.importorskip("cv2")
    path = str(tmp_path / "cv.yaml")
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1600)
    fs.write("image_height", 1200)
    fs.write("camera_matrix", np.asarray(CAM.K))
    fs.write("distortion_coefficients", np.asarray(CAM.dist)[None])
    fs.release()
    cam, size = vision.load_camera(path)
    np.testing.assert_allclose(np.asarray(cam.params), np.asarray(CAM.params), rtol=1e-15)
    assert size == (1600, 1200)
    if DATA.is_dir():
        cam, size = vision.load_camera(DATA / "camera_intr.yaml")
        assert (
            np.asarray(cam.params)[:4].tolist() == [1400.0, 1400.0, 800.0, 600.0] and size is None
        )
    bad = tmp_path / "bad.yaml"
    bad.write_text("image_width: 10\n")
    with pytest.raises(ValueError, match="bad.yaml: no camera_matrix"):
        vision.load_camera(bad)


@needs(DATA, "real ChArUco set")
def test_calibrate_camera_cli_real_set(tmp_path, capsys):
    out = tmp_path / "r.json"
    rc = main(
        [
            "calibrate",
            "camera",
            "--images",
            str(DATA / "images"),
            "--target",
            "charuco:7x5:0.036195:0.018256:DICT_6X6_250",
            "--json",
            str(out),
            "--camera-out",
            str(tmp_path / "cam.yaml"),
            "--plot",
            str(tmp_path / "p.png"),
        ]
    )
    assert rc == 0
    text = capsys.readouterr()
    assert "skipping 2.png: 4 corners" in text.err and "reprojection rms" in text.out
    res = json.loads(out.read_text())
    assert res["status"] == "ok" and len(res["images"]) == 15 and res["rms_px"] < 0.6
    cam, size = vision.load_camera(tmp_path / "cam.yaml")
    np.testing.assert_allclose(np.asarray(cam.K), res["camera_matrix"], rtol=1e-12)
    assert size == (1600, 1200) and (tmp_path / "p.png").stat().st_size > 10_000


def test_calibrate_camera_cli_errors(tmp_path, capsys):
    assert (
        main(["calibrate", "camera", "--images", str(tmp_path), "--target", "charuco:7x5:1"]) == 1
    )
    assert "target spec" in capsys.readouterr().err
    assert (
        main(["calibrate", "camera", "--images", str(tmp_path), "--target", "chessboard:7x5:1"])
        == 1
    )
    assert "no image files" in capsys.readouterr().err
