"""Integer status codes carried through jit/vmap, and their messages for the Python side."""

from __future__ import annotations

import equinox as eqx
import numpy as np

OK = 0
MAX_STEPS = 1  # the optimiser stopped before its tolerances were met
RANK_DEFICIENT = 2  # some parameter directions are not determined by the data
NONFINITE = 3  # NaN or infinity in the data or the solution
DEGENERATE = 4  # the data cannot determine the unknowns (problem-specific check)
TOO_FEW = 5  # not enough measurements for the number of unknowns
WEAK = 6  # an answer, but some directions are only weakly determined (see the covariance)

MESSAGES = {
    OK: "ok",
    MAX_STEPS: "not converged: maximum number of steps reached",
    RANK_DEFICIENT: (
        "rank deficient: some directions of the unknowns are not determined by the data"
    ),
    NONFINITE: "non-finite values (NaN or inf) in the data or the solution",
    DEGENERATE: "degenerate data: the measurements cannot determine the unknowns",
    TOO_FEW: "too few measurements for the number of unknowns",
    WEAK: "weakly determined: some directions of the unknowns are poorly determined by the data",
}


def message(code) -> str | np.ndarray:
    """Message for a concrete status code (a string), or an array of messages for a batch."""
    code = np.asarray(code)
    if code.ndim == 0:
        return MESSAGES.get(int(code), f"unknown status {int(code)}")
    return np.vectorize(
        lambda c: MESSAGES.get(int(c), f"unknown status {int(c)}"), otypes=[object]
    )(code)


class StatusResult(eqx.Module):
    """Base of every result type: ``status`` (message) and ``ok`` from its integer
    ``status_code``."""

    @property
    def status(self):
        """``"ok"`` or what went wrong (an array of messages for a batch)."""
        return message(self.status_code)

    @property
    def ok(self):
        """Boolean (array): the solve succeeded."""
        return np.asarray(self.status_code) == OK
