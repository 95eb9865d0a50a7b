"""``jaxcal demo``: a calibration on built-in simulated data, printed with its uncertainty."""

from __future__ import annotations

import time


def _paired_point_registration() -> None:
    """Register a tracked object's fiducials (object frame, mm) to tracker measurements."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    import jaxcal as jc
    from jaxcal.lie import se3

    key_truth, key_pts, key_noise = jax.random.split(jax.random.PRNGKey(2026), 3)
    T_tracker_object = se3.random(key_truth, (), translation_scale=500.0)
    fiducials = 40.0 * jax.random.normal(key_pts, (8, 3))  # mm, object frame
    sigma = 0.25  # mm, Polaris-like RMS
    measured = se3.apply(T_tracker_object, fiducials) + sigma * jax.random.normal(key_noise, (8, 3))

    def residual(x, data):
        P, Q = data
        return se3.apply(x["T_tracker_object"].T, P) - Q

    t0 = time.perf_counter()
    sol = jc.least_squares(
        residual, {"T_tracker_object": jc.Pose(jnp.eye(4))}, (fiducials, measured), unit="mm"
    )
    dt = time.perf_counter() - t0
    ang, dist = se3.distance(sol.x["T_tracker_object"], T_tracker_object)
    print("jaxcal demo: paired-point registration of a tracked object (8 fiducials, 0.25 mm noise)")
    print(sol.summary())
    print(f"true error: rotation {np.degrees(float(ang)):.4f} deg, translation {float(dist):.4f} mm")
    print(f"solve time (incl. compilation): {dt:.2f} s")


def run_demo() -> int:
    _paired_point_registration()
    return 0
