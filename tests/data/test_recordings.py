"""Recordings: exact npz/csv round trips, Human3.6M text conversion, clear refusals."""

from __future__ import annotations

import gzip
import pickle
from pathlib import Path

import numpy as np
import pytest

from forecaster.data.features import to_features
from forecaster.data.recordings import Recording, load_frames, save_frames, save_predictions
from forecaster.errors import ForecasterError
from forecaster.net.wire import Prediction

RNG = np.random.default_rng(3)


def _recording(frames: int = 30, layout: str = "h36m17", joints: int = 17) -> Recording:
    t = 1.7e9 + np.cumsum(RNG.uniform(0.02, 0.05, frames))
    return Recording(t, RNG.normal(0, 500, (frames, joints, 3)).astype(np.float32), layout)


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
@pytest.mark.parametrize(("layout", "joints"), [("h36m17", 17), ("h36m32", 32)])
def test_frame_recordings_round_trip_exactly(
    tmp_path: Path, suffix: str, layout: str, joints: int
) -> None:
    original = _recording(layout=layout, joints=joints)
    save_frames(tmp_path / f"r{suffix}", original)
    loaded = load_frames(tmp_path / f"r{suffix}", layout)
    np.testing.assert_array_equal(loaded.t, original.t)
    np.testing.assert_array_equal(loaded.joints, original.joints)
    assert loaded.joints.dtype == np.float32 and loaded.layout == layout


def test_csv_header_names_the_layout_joints(tmp_path: Path) -> None:
    save_frames(tmp_path / "r.csv", _recording(2))
    header = (tmp_path / "r.csv").read_text().splitlines()[0].split(",")
    assert header[:4] == ["t", "hip_x", "hip_y", "hip_z"] and header[-1] == "r_wrist_z"
    with pytest.raises(ForecasterError, match="layout 'h36m17', expected 'h36m32'"):
        load_frames(tmp_path / "r.csv", "h36m32")


@pytest.mark.parametrize("suffix", [".txt", ".txt.gz"])
def test_h36m_text_is_converted_at_25_hz(tmp_path: Path, suffix: str) -> None:
    expmap = np.zeros((20, 99))
    expmap[:, 3:] = RNG.normal(0, 0.2, (20, 96))
    text = "\n".join(",".join(f"{v:.6f}" for v in row) for row in expmap)
    path = tmp_path / f"walking_1{suffix}"
    if suffix == ".txt.gz":
        with gzip.open(path, "wt") as handle:
            handle.write(text)
    else:
        path.write_text(text)
    loaded = load_frames(path, "h36m17")
    rounded = np.array([[float(f"{v:.6f}") for v in row] for row in expmap[::2]])
    expected = to_features(rounded, "xyz", "h36m17").reshape(10, 17, 3)
    np.testing.assert_allclose(loaded.joints, expected, atol=1e-3)
    np.testing.assert_allclose(loaded.t, np.arange(10) * 0.04)


def test_prediction_recordings_are_written_and_refused_by_replay(tmp_path: Path) -> None:
    controls = {"action": None, "transition_frames": 0, "overrides": {}, "revision": 0}
    joints = RNG.normal(size=(3, 25, 17, 3)).astype(np.float32)
    times = (1.0, 1.1, 1.2)
    predictions = [
        Prediction("a", i, i + 24, *times, 25.0, "zero-velocity", controls, 0, joints[i])
        for i in range(3)
    ]
    for suffix in (".npz", ".csv"):
        save_predictions(tmp_path / f"p{suffix}", predictions)
        with pytest.raises(ForecasterError, match="predictions recording"):
            load_frames(tmp_path / f"p{suffix}", "h36m17")
    with np.load(tmp_path / "p.npz", allow_pickle=False) as data:
        assert data["joints"].shape == (3, 25, 17, 3)
        np.testing.assert_array_equal(data["input_seq"], [24, 25, 26])
    assert len((tmp_path / "p.csv").read_text().splitlines()) == 1 + 3 * 25
    from forecaster.data.recordings import load_predictions, recording_kind

    assert recording_kind(tmp_path / "p.npz") == "predictions"
    np.testing.assert_array_equal(load_predictions(tmp_path / "p.npz").t_publish, [1.2] * 3)
    assert load_predictions(tmp_path / "p.csv").t_publish is None
    with pytest.raises(ForecasterError, match="only .npz recordings"):
        recording_kind(tmp_path / "p.csv")


def test_bad_files_are_named(tmp_path: Path) -> None:
    (tmp_path / "a.csv").write_text("t,x\n1,2\n")
    (tmp_path / "b.json").write_text("{}")
    bad_times = _recording(3)
    bad_times = Recording(bad_times.t[::-1].copy(), bad_times.joints, "h36m17")
    save_frames(tmp_path / "c.npz", bad_times)
    for name, message in [
        ("a.csv", "header must be"),
        ("b.json", "unsupported file type"),
        ("c.npz", "strictly increasing"),
        ("missing.npz", "missing.npz"),
    ]:
        with pytest.raises(ForecasterError, match=message):
            load_frames(tmp_path / name, "h36m17")


@pytest.mark.parametrize("loader", ["frames", "predictions"])
def test_npz_files_that_are_not_recordings_are_refused_in_our_words(tmp_path, loader):
    from forecaster.data.recordings import load_predictions

    load = (lambda p: load_frames(p, "h36m17")) if loader == "frames" else load_predictions
    objects = tmp_path / "objects.npz"
    np.savez(objects, kind=np.array(["frames"], dtype=object))
    pickled = tmp_path / "pickled.npz"
    pickled.write_bytes(pickle.dumps({"kind": "frames"}))
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(other.read_bytes()[:100])
    expected = {
        objects: "pickled Python objects, which are never loaded",
        pickled: "pickled Python objects, which are never loaded",
        other: "it has no 'kind' array",
        truncated: "not a readable .npz",
    }
    for path, message in expected.items():
        with pytest.raises(ForecasterError, match=message) as info:
            load(path)
        assert "allow_pickle" not in str(info.value) and str(info.value).startswith(str(path))
