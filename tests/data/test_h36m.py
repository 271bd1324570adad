import gzip
import time
import warnings

import numpy as np
import pytest

from forecaster.data import h36m
from forecaster.data.features import Normalizer, WindowDataset, to_features
from forecaster.errors import ForecasterError, ForecasterNote, run_guarded


def _write(path, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    text = "\n".join(",".join(str(v) for v in row) for row in rows) + "\n"
    if path.suffix == ".gz":
        with gzip.open(path, "wt") as handle:
            handle.write(text)
    else:
        path.write_text(text)


def test_reads_txt_and_gz_and_downsamples(tmp_path):
    rows = np.arange(10 * 99, dtype=float).reshape(10, 99)
    _write(tmp_path / "S1" / "walking_1.txt", rows)
    _write(tmp_path / "S1" / "walking_2.txt.gz", rows)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = h36m.load_subjects(tmp_path, ["S1"], ["walking", "eating"])
    assert set(out) == {("S1", "walking", 1), ("S1", "walking", 2)}
    assert np.array_equal(out[("S1", "walking", 1)], rows[::2])
    assert len(caught) == 1 and caught[0].category is ForecasterNote
    assert "S1/eating_1, S1/eating_2" in str(caught[0].message)


def test_recorded_rate_keeps_50_hz_and_downsample_takes_either_phase(tmp_path):
    rows = np.arange(11 * 99, dtype=float).reshape(11, 99)
    _write(tmp_path / "S1" / "walking_1.txt", rows)
    out = h36m.load_subjects(tmp_path, ["S1"], ["walking"], (1,), recorded_rate=True)
    assert np.array_equal(out[("S1", "walking", 1)], rows)
    even, odd = h36m.downsample(rows), h36m.downsample(rows, phase=1)
    assert np.array_equal(even, rows[0::2]) and np.array_equal(odd, rows[1::2])
    assert len(even) + len(odd) == len(rows)  # every recorded frame, once
    with pytest.raises(ForecasterError, match="phase must be 0 or 1"):
        h36m.downsample(rows, phase=2)


def test_missing_files_are_one_note_line_under_a_command(tmp_path, capsys):
    rows = np.zeros((4, 99))
    for action in h36m.ACTIONS[:2]:
        _write(tmp_path / "S1" / f"{action}_1.txt", rows)

    def body() -> int:
        h36m.load_subjects(tmp_path, ["S1"])
        return 0

    assert run_guarded("forecaster x", body) == 0
    err = capsys.readouterr().err.splitlines()
    assert err == [
        f"forecaster x: note: 28 sequence file(s) missing under {tmp_path} (S1/walking_2, "
        "S1/eating_2, S1/smoking_1, S1/smoking_2 and 24 more): skipped"
    ]


def test_the_test_subject_gets_a_note_not_a_refusal(capsys):
    assert run_guarded("forecaster x", lambda: h36m.note_test_subject("S5") or 0) == 0
    assert run_guarded("forecaster x", lambda: h36m.note_test_subject("S11") or 0) == 0
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith("forecaster x: note: S5 is the held-out test")


@pytest.mark.parametrize(
    ("content", "message"),
    [
        ("", "empty file"),
        ("1,2,3\n", ":1: expected 99"),
        (",".join(["0"] * 99) + "\n" + ",".join(["x"] * 99) + "\n", ":2: non-numeric"),
        (",".join(["nan"] * 99) + "\n", ":1: NaN"),
    ],
)
def test_bad_files_name_file_and_line(tmp_path, content, message):
    path = tmp_path / "bad.txt"
    path.write_text(content)
    with pytest.raises(ForecasterError, match=message) as info:
        h36m.read_sequence(path)
    assert "bad.txt" in str(info.value)


def test_missing_directory_is_one_clear_error(tmp_path):
    with pytest.raises(ForecasterError, match="does not exist"):
        h36m.load_subjects(tmp_path / "nope", ["S1"])


def test_normalizer_uses_training_std(data_dir):
    seqs = h36m.load_subjects(data_dir, ["S1"], ["walking"])
    norm = Normalizer.fit(list(seqs.values()))
    assert 40 < norm.n_used < 99  # end-effector "Site" joints carry no rotation
    x = next(iter(seqs.values()))
    back = norm.denormalize(norm.normalize(x), fill=x)
    assert np.allclose(back, x, atol=1e-4)
    # a checkpoint's copy of it (to_dict, from_dict) matches; another subject's does not
    assert norm.matches(Normalizer.from_dict(norm.to_dict()))
    other = Normalizer.fit(list(h36m.load_subjects(data_dir, ["S6"], ["walking"]).values()))
    assert not norm.matches(other)


def test_windows_reproducible_and_fast(data_dir):
    seqs = h36m.load_subjects(data_dir, ["S1"], ["walking", "eating"])
    feats = [to_features(s, "xyz", "h36m17").astype(np.float32) for s in seqs.values()]
    labels = [h36m.action_index(k[1]) for k in seqs]
    a = WindowDataset(feats, labels, length=500, seed=7)
    b = WindowDataset(feats, labels, length=500, seed=7)
    obs, fut, act = a[3]
    assert obs.shape == (25, 51) and fut.shape == (25, 51) and int(act) in labels
    assert all(np.array_equal(a[i][0], b[i][0]) for i in range(20))
    seq, start = a.locate(3)
    assert np.allclose(obs.numpy(), feats[seq][start : start + 25])
    assert np.allclose(fut.numpy(), feats[seq][start + 25 : start + 50])
    begin = time.perf_counter()
    for i in range(len(a)):
        a[i]
    per_item = (time.perf_counter() - begin) / len(a)
    print(f"window fetch: {per_item * 1e6:.1f} us")  # measured, not asserted
