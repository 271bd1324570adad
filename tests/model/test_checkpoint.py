"""Checkpoints refuse code-carrying pickles and carry SHA-256 digests checked on load."""

import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from forecaster.errors import ForecasterError
from forecaster.model.checkpoint import DIGEST, load_checkpoint, read_checkpoint, sidecar_path
from forecaster.resources import MODELS_DIR
from tests.tiny_model import save_tiny_checkpoint


class _RunsCode:
    def __reduce__(self):
        return (print, ("this would have run",))


def _flip(path: Path, offset: int) -> None:
    data = bytearray(path.read_bytes())
    data[offset] ^= 0x40
    path.write_bytes(bytes(data))


def _weights_offset(path: Path) -> int:
    """Where the bytes of the checkpoint's largest tensor start in the file."""
    state = torch.load(path, weights_only=True)["model"]
    largest = max(state.values(), key=torch.Tensor.numel)
    offset = path.read_bytes().find(largest.numpy().tobytes())
    assert offset > 0
    return offset


def test_a_saved_checkpoint_carries_both_digests_and_loads(tmp_path):
    path = save_tiny_checkpoint(tmp_path / "best.pt")
    assert len(read_checkpoint(path)[DIGEST]) == 64
    assert sidecar_path(path).read_text().endswith("  best.pt\n")
    model, meta = load_checkpoint(path)
    assert meta["step"] >= 0 and model.n_features > 0


def test_a_checkpoint_saved_without_a_sidecar_loads_on_its_inner_digest(tmp_path):
    from forecaster.model.checkpoint import save_checkpoint

    model, meta = load_checkpoint(save_tiny_checkpoint(tmp_path / "best.pt"))
    bare = tmp_path / "shipped.pt"
    save_checkpoint(bare, model, meta["config"], meta["step"],
                    meta["normalizer"], sidecar=False)  # fmt: skip
    assert not sidecar_path(bare).exists()
    assert len(read_checkpoint(bare)[DIGEST]) == 64
    assert load_checkpoint(bare)[1]["step"] == meta["step"]


def test_a_flipped_weight_byte_in_a_copy_fails_in_one_line(tmp_path):
    (tmp_path / "run").mkdir()
    path = save_tiny_checkpoint(tmp_path / "run" / "best.pt")
    copy = tmp_path / "copy.pt"  # copied on its own: no sidecar, the inner digest catches it
    shutil.copy(path, copy)
    _flip(copy, _weights_offset(copy) + 5)
    with pytest.raises(ForecasterError, match="does not match its SHA-256") as info:
        load_checkpoint(copy)
    assert str(info.value).startswith(str(copy)) and "\n" not in str(info.value)


def test_any_flipped_byte_fails_where_the_sidecar_travels(tmp_path):
    path = save_tiny_checkpoint(tmp_path / "best.pt")
    _flip(path, len(path.read_bytes()) - 30)  # the zip's directory: nothing loaded changes
    with pytest.raises(ForecasterError, match=r"SHA-256 does not match best\.pt\.sha256"):
        load_checkpoint(path)


def test_a_pickle_that_would_run_code_is_refused_in_our_words(tmp_path, capsys):
    path = tmp_path / "evil.pt"
    torch.save({"format": "forecaster-amgan/1", "x": _RunsCode()}, path)
    with pytest.raises(ForecasterError, match="refused: it holds Python objects") as info:
        load_checkpoint(path)
    message = str(info.value)
    assert "weights_only" not in message and "\n" not in message
    assert capsys.readouterr().out == ""  # nothing ran


def test_plain_pickles_are_not_checkpoints(tmp_path):
    path = tmp_path / "plain.pt"
    path.write_bytes(pickle.dumps({"a": np.zeros(3)}))
    with pytest.raises(ForecasterError, match="plain.pt") as info:
        load_checkpoint(path)
    assert "weights_only" not in str(info.value)


def test_an_unwritable_destination_is_one_line(tmp_path):
    with pytest.raises(ForecasterError, match="cannot write checkpoint"):
        save_tiny_checkpoint(tmp_path / "no such folder" / "best.pt")


def test_the_shipped_checkpoints_still_load():
    for name in ("default", "benchmark"):
        model, _ = load_checkpoint(MODELS_DIR / f"{name}.pt")
        assert model.n_features > 0


@pytest.mark.parametrize("name", ["default", "benchmark"])
def test_a_copied_shipped_model_with_a_flipped_byte_fails_in_one_line(tmp_path, name):
    copy = tmp_path / f"{name}.pt"  # away from its manifest, without a sidecar
    data = bytearray((MODELS_DIR / f"{name}.pt").read_bytes())
    load_checkpoint(MODELS_DIR / f"{name}.pt")  # the shipped file itself loads
    data[len(data) // 2] ^= 0x01  # inside the weights
    copy.write_bytes(bytes(data))
    with pytest.raises(ForecasterError, match=r"does not match its SHA-256|not a readable"):
        load_checkpoint(copy)
