"""Target detection with OpenCV's own detectors (optional dependency: ``pip install
jaxcal[vision]``)."""

from __future__ import annotations

import os
from collections.abc import Callable
from pathlib import Path

import equinox as eqx
import numpy as np
from jaxtyping import Array, Bool, Float

from ._targets import Target

__all__ = ["Observations", "detect", "load_images", "require_cv2"]

_IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def require_cv2():
    """``cv2``, or an ImportError naming the extra that installs it."""
    try:
        import cv2
    except ImportError as exc:  # pragma: no cover - exercised by monkeypatching in the tests
        raise ImportError(
            "jaxcal.vision detection and image simulation need OpenCV: pip install jaxcal[vision] "
            f"(opencv-python-headless) ({exc})"
        ) from None
    return cv2


class Observations(eqx.Module):
    """Detected target points, fixed shapes with a mask (every input image keeps its row).

    Attributes:
        pixels: ``(N, P, 2)`` sub-pixel corners, ``(u, v)`` with the origin at the centre of the
        top-left
            pixel (OpenCV); zeros where not detected.
        mask: ``(N, P)`` True where point ``j`` of the target was detected in image ``i``.
        image_size: ``(width, height)``.
        names: image names (file names, or ``"0"``, ``"1"``... for arrays).
    """

    pixels: Float[Array, "N P 2"]
    mask: Bool[Array, "N P"]
    image_size: tuple[int, int] = eqx.field(static=True)
    names: tuple[str, ...] = eqx.field(static=True)

    @property
    def counts(self) -> np.ndarray:
        """Points detected per image."""
        return np.asarray(self.mask).sum(-1)

    def report(self) -> str:
        """One line per image: name and points found (``none`` where detection failed)."""
        P = self.mask.shape[-1]
        return "\n".join(
            f"{n}: {c}/{P}" + ("  (none)" if c == 0 else "")
            for n, c in zip(self.names, self.counts, strict=False)
        )

    def select(self, index) -> Observations:
        """Subset of images (``index``: slice, ints or a boolean array)."""
        idx = np.arange(len(self.names))[index]
        return Observations(
            np.asarray(self.pixels)[idx],
            np.asarray(self.mask)[idx],
            self.image_size,
            tuple(self.names[i] for i in np.atleast_1d(idx)),
        )


def _dictionary(cv2, name: str):
    try:
        code = getattr(cv2.aruco, name)
    except AttributeError:
        raise ValueError(
            f"unknown ArUco dictionary {name!r} (an OpenCV name such as 'DICT_6X6_250')"
        ) from None
    return cv2.aruco.getPredefinedDictionary(code)


def opencv_board(target: Target):
    """The ``cv2.aruco.CharucoBoard`` of a ChArUco :class:`Target`."""
    cv2 = require_cv2()
    if target.kind != "charuco":
        raise ValueError(f"opencv_board: needs a charuco target, got {target.kind}")
    return cv2.aruco.CharucoBoard(
        (target.cols, target.rows),
        target.square,
        target.marker,
        _dictionary(cv2, target.dictionary),
    )


def load_images(source) -> tuple[list[np.ndarray], list[str]]:
    """Images from a directory (sorted numerically where names are numbers), a list of paths or a
    list/array of images; returns ``(images, names)``."""
    cv2 = require_cv2()
    if isinstance(source, (str, os.PathLike)):
        d = Path(source)
        if not d.is_dir():
            raise ValueError(f"images: {d} is not a directory")
        files = [p for p in d.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES]
        if not files:
            raise ValueError(f"images: no image files ({', '.join(_IMAGE_SUFFIXES)}) in {d}")
        files.sort(key=lambda p: (0, int(p.stem), "") if p.stem.isdigit() else (1, 0, p.name))
        source = files
    images, names = [], []
    for i, item in enumerate(source):
        if isinstance(item, (str, os.PathLike)):
            img = cv2.imread(str(item), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise ValueError(f"images: cannot read {item}")
            images.append(img)
            names.append(Path(item).name)
        else:
            images.append(np.asarray(item))
            names.append(str(i))
    return images, names


def _gray(cv2, img):
    img = np.asarray(img)
    if img.dtype != np.uint8:
        img = np.clip(img, 0, 255).astype(np.uint8)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    if img.ndim == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    return img


def _detector(cv2, target: Target) -> Callable:
    P = target.num_points
    if target.kind == "charuco":
        det = cv2.aruco.CharucoDetector(opencv_board(target))

        def run(gray):
            corners, ids, _, _ = det.detectBoard(gray)
            out = np.zeros((P, 2)), np.zeros(P, bool)
            if ids is not None and len(ids):
                ids = np.asarray(ids).ravel()
                out[0][ids] = np.asarray(corners, np.float64).reshape(-1, 2)
                out[1][ids] = True
            return out

        return run
    if target.kind == "chessboard":

        def run(gray):
            ok, corners = cv2.findChessboardCornersSB(
                gray, target.pattern_size, cv2.CALIB_CB_ACCURACY
            )
            if not ok:
                return np.zeros((P, 2)), np.zeros(P, bool)
            return np.asarray(corners, np.float64).reshape(P, 2), np.ones(P, bool)

        return run
    if target.kind == "circle_grid":
        flags = cv2.CALIB_CB_ASYMMETRIC_GRID if target.asymmetric else cv2.CALIB_CB_SYMMETRIC_GRID

        def run(gray):
            ok, centres = cv2.findCirclesGrid(gray, target.pattern_size, flags=flags)
            if not ok:
                return np.zeros((P, 2)), np.zeros(P, bool)
            return np.asarray(centres, np.float64).reshape(P, 2), np.ones(P, bool)

        return run
    raise ValueError(f"detect: unknown target kind {target.kind!r}")


def detect(images, target: Target, *, progress: bool = False) -> Observations:
    """Detect ``target`` in every image with OpenCV's detector for its kind
    (``aruco.CharucoDetector.detectBoard``, ``findChessboardCornersSB``, ``findCirclesGrid``).

    ``images``: a directory, a list of paths, or a list/array of images (gray or BGR, uint8). Images
    with partial (ChArUco) or no detections keep their row with what was found; see
    :meth:`Observations.report`. ``progress`` prints a bar on stderr. Needs ``jaxcal[vision]``.
    """
    if not isinstance(target, Target):
        raise TypeError(
            f"detect: target must be a jaxcal.vision.Target, got {type(target).__name__}"
        )
    cv2 = require_cv2()
    imgs, names = load_images(images)
    if not imgs:
        raise ValueError("detect: no images")
    run = _detector(cv2, target)
    sizes = {(int(im.shape[1]), int(im.shape[0])) for im in imgs}
    if len(sizes) != 1:
        raise ValueError(f"detect: images differ in size: {sorted(sizes)}")
    pixels, mask = [], []
    bar = _bar(len(imgs)) if progress else None
    for img in imgs:
        px, m = run(_gray(cv2, img))
        pixels.append(px)
        mask.append(m)
        if bar:
            bar()
    return Observations(np.stack(pixels), np.stack(mask), sizes.pop(), tuple(names))


def _bar(total: int):
    import sys

    state = {"i": 0}

    def step():
        state["i"] += 1
        i = state["i"]
        filled = int(30 * i / total)
        sys.stderr.write(f"\rdetecting [{'#' * filled}{'.' * (30 - filled)}] {i}/{total}")
        if i == total:
            sys.stderr.write("\n")
        sys.stderr.flush()

    return step
