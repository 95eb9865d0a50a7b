"""Shared helpers of the AX=XB tests (a module, not a test file): OpenCV's own hand-eye test
protocol rebuilt in numpy, a cv2.calibrateHandEye wrapper, and error metrics.

The protocol follows OpenCV's modules/calib3d/test/test_calibration_hand_eye.cpp: rotation vectors
``theta * axis`` with ``axis`` uniform in ``[-1, 1]^3`` (not normalised) and ``theta`` uniform in a
range with a random sign; translations uniform per axis with random signs; X rotation 10-50 deg,
translation 0.05-0.5; noise (when asked) on ``T_cam_target`` only: rvec sigma 0.002, t sigma 0.005.
(OpenCV's test also perturbs a copy of the gripper pose that it never uses afterwards.)
"""

from __future__ import annotations

import cv2
import numpy as np

CV_METHODS = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
# OpenCV's own accuracy thresholds for the noisy protocol (rvec and tvec difference norms).
CV_EPS_RVEC_NOISE = {
    "tsai": 2e-2,
    "park": 2e-2,
    "horaud": 2e-2,
    "andreff": 1e-2,
    "daniilidis": 1e-2,
}
CV_EPS_TVEC_NOISE = 5e-2


def pose(R, t):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.ravel(t)
    return T


def inv(T):
    R, t = T[..., :3, :3], T[..., :3, 3]
    out = np.zeros_like(T)
    Rt = np.swapaxes(R, -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, t)
    out[..., 3, 3] = 1.0
    return out


def rodrigues(rvec):
    return cv2.Rodrigues(np.asarray(rvec, float).reshape(3, 1))[0]


def rvec_of(R):
    return cv2.Rodrigues(np.asarray(R, float))[0].ravel()


def _cv_pose(rng, min_theta, max_theta, tmin, tmax):
    axis = rng.uniform(-1.0, 1.0, 3)
    theta = rng.uniform(min_theta, max_theta) * np.sign(rng.uniform(-1.0, 1.0))
    t = rng.uniform(tmin, tmax, 3) * np.sign(rng.uniform(-1.0, 1.0, 3))
    return pose(rodrigues(theta * axis), t)


def opencv_problem(rng, n_poses=10, noise=False):
    """``(T_base_gripper (N,4,4), T_cam_target (N,4,4), X = T_gripper_cam)`` by OpenCV's
    protocol."""
    d = np.pi / 180.0
    X = _cv_pose(rng, 10 * d, 50 * d, 0.05, 0.5)
    T_base_target = _cv_pose(rng, 5 * d, 85 * d, 0.5, 3.5)
    G, C = [], []
    for _ in range(n_poses):
        Gi = _cv_pose(rng, 5 * d, 45 * d, 0.5, 1.5)
        Ci = inv(X) @ inv(Gi) @ T_base_target
        if noise:
            rv = rvec_of(Ci[:3, :3]) + rng.normal(0.0, 0.002, 3)
            Ci = pose(rodrigues(rv), Ci[:3, 3] + rng.normal(0.0, 0.005, 3))
        G.append(Gi)
        C.append(Ci)
    return np.array(G), np.array(C), X


def opencv_batch(seed, n_problems, n_poses=10, noise=False):
    rng = np.random.default_rng(seed)
    out = [opencv_problem(rng, n_poses, noise) for _ in range(n_problems)]
    return tuple(np.array(a) for a in zip(*out, strict=False))


def cv_hand_eye(G, C, method, setup="eye_in_hand"):
    """cv2.calibrateHandEye on ``T_base_gripper`` / ``T_cam_target`` stacks; returns ``X`` (4x4).
    OpenCV's names: R_gripper2base = R_base_gripper, R_target2cam = R_cam_target; eye-to-hand passes
    base2gripper in place of gripper2base."""
    G = np.asarray(G) if setup == "eye_in_hand" else inv(np.asarray(G))
    C = np.asarray(C)
    R, t = cv2.calibrateHandEye(
        list(G[:, :3, :3]),
        list(G[:, :3, 3]),
        list(C[:, :3, :3]),
        list(C[:, :3, 3]),
        method=CV_METHODS[method],
    )
    return pose(R, t)


def rvec_tvec_diff(X_est, X_true):
    """OpenCV's test metrics: ``|rvec_est - rvec_true|`` and ``|t_est - t_true|``."""
    X_est, X_true = np.asarray(X_est), np.asarray(X_true)
    rv = np.array(
        [
            np.linalg.norm(rvec_of(a[:3, :3]) - rvec_of(b[:3, :3]))
            for a, b in zip(X_est.reshape(-1, 4, 4), X_true.reshape(-1, 4, 4), strict=True)
        ]
    )
    tv = np.linalg.norm(X_est[..., :3, 3] - X_true[..., :3, 3], axis=-1).reshape(-1)
    return rv, tv


def pose_error(X_est, X_true):
    """Rotation angle (rad) of ``R_true^T R_est`` and translation distance, per problem."""
    X_est, X_true = np.asarray(X_est).reshape(-1, 4, 4), np.asarray(X_true).reshape(-1, 4, 4)
    E = np.swapaxes(X_true[:, :3, :3], -1, -2) @ X_est[:, :3, :3]
    cosang = np.clip((np.trace(E, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0)
    # arccos is ill-conditioned near 0: use the antisymmetric part there.
    s = (
        np.linalg.norm(
            np.stack(
                [E[:, 2, 1] - E[:, 1, 2], E[:, 0, 2] - E[:, 2, 0], E[:, 1, 0] - E[:, 0, 1]], -1
            ),
            axis=-1,
        )
        / 2
    )
    ang = np.arctan2(s, cosang)
    return ang, np.linalg.norm(X_est[:, :3, 3] - X_true[:, :3, 3], axis=-1)


# The 4 stations of OpenCV's regression test for issue 24871 (regression_24871 in
# test_calibration_hand_eye.cpp; motion angles up to 176 deg), and its true X (T_cam2gripper).
ISSUE_24871_X = np.array([[0, 0, -1, 0.1], [1, 0, 0, 0.2], [0, -1, 0, 0.3], [0, 0, 0, 1.0]])
ISSUE_24871_R_TARGET2CAM = np.array(
    [
        [
            0.04964505493834381,
            0.5136826827431226,
            0.8565427426404346,
            -0.3923117691818854,
            0.7987004864191318,
            -0.4562554205214679,
            -0.9184916136152514,
            -0.3133809733274676,
            0.2411752915926112,
        ],
        [
            -0.3048000068139332,
            0.6971848192711539,
            0.6488684640388026,
            -0.9377589344241749,
            -0.3387497187353627,
            -0.07652979135179161,
            0.1664486009369332,
            -0.6318084803439735,
            0.7570422097951847,
        ],
        [
            -0.590234879685801,
            -0.7051138289845309,
            -0.3929850823848928,
            0.6017371069678565,
            -0.7088332765096816,
            0.3680595606834615,
            -0.5380847896941907,
            -0.01923211603859842,
            0.8426712792141644,
        ],
        [
            0.7643667483125168,
            -0.08523002870239212,
            0.63912386614923,
            -0.2583463792779588,
            0.8676987164647345,
            0.424683512464778,
            -0.5907627462764713,
            -0.489729292214425,
            0.6412211770980741,
        ],
    ]
).reshape(4, 3, 3)
ISSUE_24871_T_TARGET2CAM = np.array(
    [
        [-1.588728904724121, 0.07843752950429916, -1.002813339233398],
        [-1.906493663787842, -0.07281044125556946, 0.6088893413543701],
        [-0.9809040427207947, -0.2707894444465637, -0.2577074766159058],
        [-1.58987033367157, -1.924914002418518, -0.3109001517295837],
    ]
)
ISSUE_24871_R_GRIPPER2BASE = np.array(
    [
        [
            -0.4143743581399177,
            -0.6105088815982459,
            -0.6749613298595637,
            -0.1598851232573451,
            -0.6812625208693498,
            0.71436554019614,
            -0.895952364066927,
            0.4039310376145889,
            0.1846864320259794,
        ],
        [
            0.7262439860936567,
            -0.201662933718935,
            -0.6571923111439066,
            -0.4640017362244384,
            -0.8491808316335328,
            -0.2521791108852766,
            -0.5072199339965884,
            0.4880819361030014,
            -0.7102844234575628,
        ],
        [
            0.2541996332132083,
            0.6186461729765909,
            0.7434106934499181,
            0.2194912986375709,
            0.711701808961156,
            -0.6673111005698995,
            -0.9419161938817396,
            0.3328024155303503,
            0.04512688689130734,
        ],
        [
            0.116348305340805,
            -0.9917998080681939,
            0.0528792261688552,
            -0.2760629007224059,
            0.01884966191381591,
            0.9609547154213178,
            -0.9540714578526358,
            -0.1264034452126562,
            -0.2716060057313114,
        ],
    ]
).reshape(4, 3, 3)
ISSUE_24871_T_GRIPPER2BASE = np.array(
    [
        [-1.249274406461827, -1.916570771580279, 2.005069553422765],
        [-0.7375172846804027, -2.579760910816792, 1.336561572270101],
        [-1.040123533893404, -0.1303773962721222, 1.068029475621886],
        [-2.551899142554571, -2.986937398237611, 1.317613923218308],
    ]
)


def issue_24871():
    G = np.array(
        [
            pose(R, t)
            for R, t in zip(ISSUE_24871_R_GRIPPER2BASE, ISSUE_24871_T_GRIPPER2BASE, strict=False)
        ]
    )
    C = np.array(
        [
            pose(R, t)
            for R, t in zip(ISSUE_24871_R_TARGET2CAM, ISSUE_24871_T_TARGET2CAM, strict=False)
        ]
    )
    return G, C, ISSUE_24871_X
