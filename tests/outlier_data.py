"""Bad camera poses for the outlier tests (``tests/test_robust_auto.py``): a planar target read
upside down, and heavy-tailed (Student-t) pose errors, on a fraction of the stations of
``jc.sim.hand_eye_problem`` cells."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import jaxcal as jc
from jaxcal.lie import se3

SIGMA_ROT, SIGMA_T = np.radians(0.1), 0.5  # camera noise per axis (rad, mm), as bench/


def cells(seed: int, n_problems: int, n_poses: int = 20):
    """``n_problems`` eye-in-hand problems (mm), camera noise 0.1 deg / 0.5 mm."""
    return jc.sim.hand_eye_problem(
        jax.random.PRNGKey(seed),
        n_poses=n_poses,
        rotation_noise=SIGMA_ROT,
        translation_noise=SIGMA_T,
        scale=1000.0,
        shape=(n_problems,),
    )


def bad_stations(seed: int, n_problems: int, n_poses: int, fraction: float = 0.2):
    """``(n_problems, n_poses)`` bool: ``round(fraction * n_poses)`` stations per problem, at random
    positions."""
    k = int(round(fraction * n_poses))
    keys = jax.random.split(jax.random.PRNGKey(seed), n_problems)
    order = np.asarray(jax.vmap(lambda kk: jax.random.permutation(kk, n_poses))(keys))
    bad = np.zeros((n_problems, n_poses), bool)
    np.put_along_axis(bad, order[:, :k], True, axis=1)
    return bad


def flip_transform(axis: str = "normal"):
    """``T_target_target'`` of a planar board read rotated by pi about an axis through its centre
    (the simulated target origin, the point the camera looks at): ``"normal"`` (its z-axis: a
    symmetric chessboard's corners numbered from the opposite corner, the ambiguity of symmetric
    boards) or ``"inplane"`` (its x-axis: the board taken as seen from behind)."""
    T = np.eye(4)
    T[:3, :3] = np.diag([-1.0, -1.0, 1.0]) if axis == "normal" else np.diag([1.0, -1.0, -1.0])
    return T


def flipped(C, bad, axis: str = "normal"):
    """``T_cam_target`` with the stations in ``bad`` read flipped: ``C @ flip_transform(axis)``."""
    C = np.array(C)
    C[bad] = C[bad] @ flip_transform(axis)
    return C


def student_t(seed: int, C, bad, scale: float = 5.0, dof: float = 3.0):
    """``T_cam_target`` with the stations in ``bad`` perturbed by Student-t (``dof``) errors,
    ``scale`` times the camera noise per component (``R Exp(e_R)``, ``t + e_t``)."""
    C = np.array(C)
    e = np.asarray(jax.random.t(jax.random.PRNGKey(seed), dof, C.shape[:-2] + (6,)))
    e = e * scale * np.array([SIGMA_ROT] * 3 + [SIGMA_T] * 3)
    E = np.asarray(se3.exp(jnp.asarray(e)))
    # se3.exp puts the translation through the left Jacobian; compose rotation and shift apart.
    P = np.array(C)
    P[..., :3, :3] = C[..., :3, :3] @ E[..., :3, :3]
    P[..., :3, 3] = C[..., :3, 3] + e[..., 3:]
    C[bad] = P[bad]
    return C


def errors(X, X_true):
    """``(rotation deg, translation mm)`` per problem."""
    angle, dist = se3.distance(jnp.asarray(X), jnp.asarray(X_true))
    return np.degrees(np.asarray(angle)), np.asarray(dist)
