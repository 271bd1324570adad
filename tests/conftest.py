"""Shared fixtures: where the shared Human3.6M data lives, and skipping without it."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED_DATA = Path(os.environ.get("FORECASTER_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def data_dir() -> Path:
    """The Human3.6M expmap release in ../shared/data/h3.6m (skip where absent)."""
    path = SHARED_DATA / "h3.6m"
    if not (path / "S11").is_dir():
        pytest.skip(f"Human3.6M data not found at {path} (needs ../shared/data beside the repo)")
    return path


@pytest.fixture(scope="session")
def golden() -> dict:
    """Independent zero-velocity reference numbers on S11."""
    import json

    path = SHARED_DATA / "golden" / "zero_velocity_S11.json"
    if not path.is_file():
        pytest.skip(f"golden file not found at {path}")
    return json.loads(path.read_text())


@pytest.fixture(scope="session")
def trained_checkpoint() -> Path:
    """A trained xyz h36m17 checkpoint: $FORECASTER_TEST_CHECKPOINT, else the shipped
    ``default`` model (skip where neither exists)."""
    env = os.environ.get("FORECASTER_TEST_CHECKPOINT")
    path = Path(env) if env else REPO / "forecaster" / "assets" / "models" / "default.pt"
    if not path.is_file():
        pytest.skip(f"no trained checkpoint at {path} (set FORECASTER_TEST_CHECKPOINT)")
    return path
