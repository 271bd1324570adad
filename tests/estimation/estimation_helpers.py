"""Test helpers for the estimator's tests (a module of its own: ``conftest`` names clash)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def shifted_sequence(source: Path, folder: Path, count: int) -> Path:
    """``count`` frames of the photograph, shifted and scaled a little more each frame."""
    import cv2

    image = cv2.imread(str(source))
    height, width = image.shape[:2]
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(count):
        phase = 2 * np.pi * i / count
        scale, dx = 1.0 + 0.05 * np.sin(phase), 15.0 * np.sin(phase)
        warp = cv2.getRotationMatrix2D((width / 2, height / 2), 0.0, scale)
        warp[0, 2] += dx
        frame = cv2.warpAffine(image, warp, (width, height), borderMode=cv2.BORDER_REPLICATE)
        cv2.imwrite(str(folder / f"frame{i:04d}.png"), frame)
    return folder
