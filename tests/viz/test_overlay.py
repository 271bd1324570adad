"""Drawing over camera frames: the weak-perspective fit and the overlay video."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from forecaster.estimation.retarget import rest_pose
from forecaster.viz.overlay import OverlayRenderer, fit_image_camera


def test_fit_recovers_the_view_that_made_the_pixels() -> None:
    joints = rest_pose() + np.random.default_rng(0).normal(scale=40.0, size=(17, 3))
    scale, shift = 0.3, np.array([250.0, 330.0])
    pixels = np.stack([scale * joints[:, 0], -scale * joints[:, 1]], 1) + shift
    camera = fit_image_camera(joints, pixels, (640, 480))
    assert camera is not None
    np.testing.assert_allclose(camera.project(joints), pixels, atol=1e-6)
    weights = np.zeros(17)
    weights[:5] = 1.0
    bad = pixels.copy()
    bad[5:] += 200.0  # joints not counted cannot pull the fit
    camera = fit_image_camera(joints, bad, (640, 480), weights)
    np.testing.assert_allclose(camera.project(joints)[:5], pixels[:5], atol=1e-6)


def test_overlay_video_has_a_frame_per_image(tmp_path: Path) -> None:
    image = np.full((240, 320, 3), 90, np.uint8)
    joints = rest_pose()
    pixels = np.stack([0.1 * joints[:, 0], -0.1 * joints[:, 1]], 1) + (160.0, 180.0)
    with OverlayRenderer(tmp_path / "out.mp4", 25.0, "h36m17", "cam") as renderer:
        drawn = renderer.add(image, 0, joints, pixels)
        renderer.add(image, 1)  # no person: the frame itself
        renderer.add(np.full((480, 640, 3), 90, np.uint8), 2, joints, pixels * 2)  # resized
    assert renderer.frames_written == 3
    assert drawn.shape == image.shape and np.abs(drawn.astype(int) - image).max() > 50
    capture = cv2.VideoCapture(str(renderer.path))
    count = 0
    while capture.read()[0]:
        count += 1
    assert count == 3
