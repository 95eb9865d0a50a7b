"""The public namespace: what ``jaxcal/__init__.py`` declares for type checkers is what it serves,
and each public name has one meaning."""

from __future__ import annotations

import ast
import pathlib

import numpy as np
import pytest

import jaxcal as jc
import jaxcal._api as api


def _type_checking_names() -> set[str]:
    tree = ast.parse(pathlib.Path(jc.__file__).read_text())
    names: set[str] = set()
    for node in tree.body:
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for stmt in ast.walk(node):
                if isinstance(stmt, ast.ImportFrom):
                    for alias in stmt.names:
                        assert alias.asname == alias.name, f"re-export {alias.name} as {alias.name}"
                        names.add(alias.name)
    return names


def test_type_checking_block_mirrors_the_lazy_api():
    declared = _type_checking_names()
    assert declared == set(api.__all__) | {"cli", "devices"}
    assert jc._SUBPACKAGES <= declared
    assert len(api.__all__) == len(set(api.__all__))


def test_lazy_homes_serve_the_api_objects():
    import importlib

    assert set(jc._HOME) | (jc._SUBPACKAGES - {"cli", "devices"}) == set(api.__all__)
    for name, home in jc._HOME.items():
        assert getattr(importlib.import_module(f"jaxcal.{home}"), name) is getattr(api, name)


def test_every_declared_name_resolves():
    for name in _type_checking_names():
        assert getattr(jc, name) is not None, name
    assert set(api.__all__) <= set(dir(jc))
    with pytest.raises(AttributeError):
        jc.no_such_name  # noqa: B018


def test_mean_pose_has_one_meaning():
    import jaxcal.devices as dev

    assert not hasattr(dev, "mean_pose")
    T = np.stack([np.eye(4)] * 3)
    T[:, 0, 3] = [1.0, 2.0, 3.0]
    M, cov = jc.mean_pose(T)
    np.testing.assert_allclose(np.asarray(M), dev.average_pose(T), atol=1e-12)
    assert np.shape(cov) == (6, 6)
