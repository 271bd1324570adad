"""The bundled demo clip: its layout, its provenance, and that the script remakes it."""

from __future__ import annotations

import json

import numpy as np
import pytest

from forecaster.data.recordings import load_frames
from forecaster.data.skeleton import bone_lengths, forward_kinematics
from forecaster.demo import clip as demo_clip
from forecaster.errors import ForecasterError

CLIP = demo_clip.DEFAULT_OUT


def test_the_bundled_clip_is_a_small_replayable_recording():
    assert CLIP.stat().st_size < 1_000_000
    clip = load_frames(CLIP, "h36m17")
    assert clip.joints.dtype == np.float32 and clip.joints.shape == (750, 17, 3)
    np.testing.assert_allclose(np.diff(clip.t), 0.04)
    np.testing.assert_allclose(clip.joints[:, 0], 0.0, atol=1e-3)  # root-relative
    with np.load(CLIP, allow_pickle=False) as data:
        source = json.loads(str(data["source"]))
        assert "Ionescu" in str(data["attribution"])
        assert "non-commercial" in str(data["licence"])
    assert source["subject"] == "S1"  # a training subject: never S5 (test) nor S11


def test_the_clip_has_no_jump_at_the_cut_or_anywhere():
    joints = load_frames(CLIP, "h36m17").joints.astype(np.float64)
    assert demo_clip.first_glitch(joints) == len(joints)


def test_the_cut_blends_rotations_so_bones_keep_their_length():
    rng = np.random.RandomState(0)
    first = np.cumsum(rng.normal(0, 0.01, (400, 99)), 0)
    second = np.cumsum(rng.normal(0, 0.01, (400, 99)), 0)
    first[:, :6] = second[:, :6] = 0.0
    spec = demo_clip.ClipSpec(seconds=12.0, cut_s=6.0, search_s=1.0, blend_frames=8)
    clip, segments = demo_clip.join(first, second, spec)
    assert len(clip) == 300
    lengths = bone_lengths(forward_kinematics(clip))
    np.testing.assert_allclose(lengths, lengths[:1].repeat(len(clip), 0), atol=1e-6)
    blend = segments["blend"]["clip_frames"]
    assert blend[1] - blend[0] + 1 == 8


def test_test_and_validation_subjects_are_refused(tmp_path):
    for subject in ("S5", "S11"):
        with pytest.raises(ForecasterError, match="not a training subject"):
            demo_clip.make_clip(tmp_path, demo_clip.ClipSpec(subject=subject))


def test_the_script_remakes_the_bundled_clip(tmp_path, data_dir):
    out = tmp_path / "clip.npz"
    assert demo_clip.main(["--data-dir", str(data_dir), "--out", str(out)]) == 0
    made = load_frames(out, "h36m17").joints
    np.testing.assert_allclose(made, load_frames(CLIP, "h36m17").joints, atol=1e-3)
