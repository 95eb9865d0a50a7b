"""Learned pose-error compensation: PECNN (Zhou et al., Rev. Sci. Instrum. 2023) on equinox + optax.

``fit_pecnn(B, A, key)`` learns the robot motion ``A = f(B)`` from camera motions ``B`` directly,
with no explicit hand-eye ``X``, so it can absorb non-rigid errors (kinematic errors, camera bias).
"""

from ._features import pose_to_vector, vector_to_pose
from ._fit import PECNNFit, fit_pecnn
from ._pecnn import (
    PECNN,
    Normalisation,
    PECNNEnsemble,
    param_count,
)
from ._serial import load_pecnn, save_pecnn

__all__ = [
    "PECNN",
    "PECNNEnsemble",
    "Normalisation",
    "param_count",
    "PECNNFit",
    "fit_pecnn",
    "pose_to_vector",
    "vector_to_pose",
    "save_pecnn",
    "load_pecnn",
]
