"""One base result type: every estimate derives from jc.Result, reports the same statistics by name,
summarises one problem or a batch the same way and shows its summary in a notebook."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import jaxcal as jc
from jaxcal.kinematics import KinematicCalibration, KinematicHandEye
from jaxcal.vision import CameraCalibration, ReprojectionHandEyeResult

RESULTS = [
    jc.Solution,
    jc.CalibrationResult,
    jc.LineFit,
    jc.PlaneFit,
    jc.FrameFit,
    jc.SphereFit,
    jc.CylinderFit,
    jc.PivotFit,
    jc.LaserFit,
    KinematicCalibration,
    KinematicHandEye,
    CameraCalibration,
    ReprojectionHandEyeResult,
]
COMMON = (
    "covariance",
    "std",
    "rank",
    "condition",
    "noise_variance",
    "num_steps",
    "status_code",
    "unit",
)


@pytest.mark.parametrize("cls", RESULTS, ids=lambda c: c.__name__)
def test_every_result_derives_from_the_base(cls):
    assert issubclass(cls, jc.Result)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    assert all(name in fields and fields[name].kw_only for name in COMMON)
    assert set(jc.Statistics._fields) <= set(fields)
    assert "summary" not in vars(cls), "summaries come from Result.summary via _summary_lines"


def _plane_points(batch=()):
    rng = np.random.default_rng(3)
    P = rng.normal(size=(*batch, 25, 3))
    P[..., 2] *= 0.01
    return P


def test_statistics_by_name_and_notebook_display():
    f = jc.fit_plane(_plane_points(), unit="mm")
    s = f.statistics
    assert isinstance(s, jc.Statistics) and s.rank == f.rank and s.covariance is f.covariance
    assert int(f.num_steps) == 0 and f.ok
    text = f.summary()
    assert text.startswith("plane fit: ok")
    assert f._repr_html_() == f"<pre>{text}</pre>".replace("&", "&amp;")


def test_batch_summary_is_shared():
    fb = jc.fit_plane(_plane_points((2, 3)))
    assert fb.batched
    assert fb.summary().splitlines() == ["plane fit: batch of 6 problems", "       6 x ok"]
    sb = jc.fit_sphere(
        np.stack([np.eye(3) * 2, -np.eye(3) * 2]).reshape(6, 3)[None].repeat(2, 0)
        + np.random.default_rng(0).normal(size=(2, 6, 3)) * 1e-3
    )
    assert sb.summary().startswith("sphere fit (lm): batch of 2 problems")
