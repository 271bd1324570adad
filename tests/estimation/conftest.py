"""Fixtures for the estimator's tests: its environment, the test photograph, its landmarks.

The estimator runs in ``.venv-estimator`` (``make estimator``, which ``make test`` and CI
run first); tests that need it skip, saying so, only where it was not built.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from forecaster.bench.estimator import write_astronaut
from forecaster.errors import ForecasterError
from forecaster.estimation.session import Estimate, EstimatorProcess, estimator_python


@pytest.fixture(scope="session")
def estimator() -> Path:
    """The estimator environment's Python (skip where ``make estimator`` was not run)."""
    try:
        return estimator_python()
    except ForecasterError as error:
        if os.environ.get("CI"):  # CI builds it (make test): absent there is a failure
            pytest.fail(f"{error}: make test should have built it")
        pytest.skip(f"{error} (make test builds it)")


@pytest.fixture(scope="session")
def astronaut(estimator: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """scikit-image's photograph of a person (upper body, facing the camera) as a PNG."""
    return write_astronaut(tmp_path_factory.mktemp("astronaut") / "astronaut.png")


@pytest.fixture(scope="session")
def astronaut_estimate(astronaut: Path) -> Estimate:
    """The worker's estimate for the photograph (read as a one-image folder)."""
    with EstimatorProcess(["--images", str(astronaut.parent)], send_frames=True) as worker:
        estimates = list(worker)
    assert len(estimates) == 1
    return estimates[0]
