"""Helpers of the suite (no tests): where the published data sets are, and hiding an optional
dependency."""

from __future__ import annotations

import builtins
import os
from pathlib import Path

import pytest


def shared_data(name: str) -> Path:
    """``shared/data/<name>`` beside the checkout (as in CI), else under ``$JAXCAL_DATA``."""
    for p in Path(__file__).resolve().parents:
        if (p / "shared" / "data" / name).is_dir():
            return p / "shared" / "data" / name
    return Path(os.environ.get("JAXCAL_DATA", "/nonexistent")) / name


def needs(path: Path, what: str):
    """Skip mark for tests that read the data set at ``path``."""
    return pytest.mark.skipif(not path.is_dir(), reason=f"{what} not found ({path})")


def without_module(monkeypatch, module: str) -> None:
    """Make ``import module`` raise ImportError for the rest of the test."""
    real_import = builtins.__import__

    def blocked(name, *args, **kwargs):
        if name == module:
            raise ImportError(f"No module named '{module}'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", blocked)
