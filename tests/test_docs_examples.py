"""The README's Python examples, run as written (the code is read from README.md, so an edit there
is what runs here), on simulated data with a known truth for the names they leave to the reader."""

from __future__ import annotations

import pathlib
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxcal as jc

README = pathlib.Path(__file__).resolve().parents[1] / "README.md"


def _python_block(marker: str) -> str:
    """The README's ```python block containing ``marker``."""
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    found = [b for b in blocks if marker in b]
    assert len(found) == 1, f"README.md: {len(found)} python blocks contain {marker!r}"
    return found[0]


def test_readme_least_squares_example():
    # "The solver underneath": a rigid transform from point pairs, robust loss, lengths in mm.
    rng = np.random.default_rng(0)
    T_true = jc.lie.se3.exp(jnp.array([0.1, 0.2, -0.3, 10.0, 20.0, 30.0]))
    P = rng.normal(size=(30, 3)) * 100.0
    Q = np.asarray(jc.lie.se3.apply(T_true, P)) + rng.normal(0.0, 0.1, (30, 3))
    ns = {"jc": jc, "jnp": jnp, "P": P, "Q": Q}
    exec(_python_block("jc.least_squares(residual"), ns)
    sol = ns["sol"]
    assert sol.status == "ok" and sol.covariance.shape == (6, 6) and sol.unit == "mm"
    err = np.asarray(jc.lie.se3.log(jc.lie.se3.inverse(T_true) @ sol.x["T"]))  # right tangent
    assert np.all(np.abs(err) < 5.0 * np.asarray(sol.std)), (err, sol.std)
    assert "xyz (mm)" in sol.summary()


@pytest.mark.slow  # ~30 s: 3 levels x 1000 problems, two solvers
def test_readme_monte_carlo_example(capsys):
    ns = {"jc": jc}
    exec(_python_block("jc.study.monte_carlo("), ns)
    out = capsys.readouterr().out
    assert "lm: noise" in out and "1000/1000" in out
    sweeps = ns["sweeps"]
    assert set(sweeps) == {"lm", "park"}
    coverage = np.asarray(sweeps["lm"].coverage())
    assert coverage.shape == (3, 6) and np.all(np.abs(coverage - 0.683) < 0.06), coverage
    # The maximum-likelihood refinement is at least as accurate as Park's closed form.
    lm, park = (np.median(np.asarray(sweeps[k].translation_error), axis=1) for k in ("lm", "park"))
    assert np.all(lm <= park), (lm, park)
    assert jax.config.jax_enable_x64
