"""The model manifest: named and own files are checked by size and SHA-256 at load."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from forecaster.errors import ForecasterError
from forecaster.model import shipped as manifest


@pytest.fixture
def models(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A models folder with a small ``default`` checkpoint and graph, and its manifest."""
    (tmp_path / "default.pt").write_bytes(b"checkpoint bytes " * 64)
    (tmp_path / "default.onnx").write_bytes(b"graph bytes " * 32)
    manifest.write_manifest(tmp_path)
    monkeypatch.setattr(manifest, "MODELS_DIR", tmp_path)
    return tmp_path


def test_manifest_lists_model_files_with_hash_and_size(models: Path) -> None:
    entries = json.loads((models / manifest.MANIFEST).read_text())
    assert sorted(entries) == ["default.onnx", "default.pt"]
    assert entries["default.pt"] == {
        "sha256": manifest.sha256(models / "default.pt"),
        "bytes": (models / "default.pt").stat().st_size,
    }


def test_named_models_resolve_and_verify(models: Path) -> None:
    assert manifest.resolve("default") == models / "default.pt"
    assert manifest.resolve("default", ".onnx") == models / "default.onnx"
    assert manifest.verify(models / "default.pt") == models / "default.pt"


def test_truncated_file_fails_naming_it(models: Path) -> None:
    path = models / "default.pt"
    path.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ForecasterError, match=r"default\.pt: 100 bytes.*truncated"):
        manifest.resolve("default")


def test_tampered_file_fails_naming_it(models: Path) -> None:
    path = models / "default.onnx"
    data = bytearray(path.read_bytes())
    data[10] ^= 0xFF  # same size, one byte changed
    path.write_bytes(bytes(data))
    with pytest.raises(ForecasterError, match=r"default\.onnx: SHA-256 does not match.*tampered"):
        manifest.resolve("default", ".onnx")
    with pytest.raises(ForecasterError, match="tampered"):
        manifest.verify(path)


def test_missing_files_fail_naming_them(models: Path) -> None:
    with pytest.raises(ForecasterError, match=r"shipped model 'benchmark' is missing.*benchmark"):
        manifest.resolve("benchmark")
    (models / "default.pt").unlink()
    with pytest.raises(ForecasterError, match=r"default\.pt: model file not found"):
        manifest.verify(models / "default.pt")
    with pytest.raises(ForecasterError, match=r"'.*gone\.pt' not found"):
        manifest.resolve(str(models / "gone.pt"))


def test_unknown_name_lists_the_valid_names(models: Path) -> None:
    with pytest.raises(ForecasterError, match="'nope' not found: give a path or one of: ") as info:
        manifest.resolve("nope")
    assert all(name in str(info.value) for name in manifest.NAMES)


def test_own_files_are_checked_where_their_folder_lists_them(tmp_path: Path) -> None:
    own = tmp_path / "run" / "best.pt"
    own.parent.mkdir()
    own.write_bytes(b"weights" * 10)
    assert manifest.resolve(str(own)) == own  # no manifest: taken as is
    manifest.write_manifest(own.parent)
    unlisted = own.with_name("other.pt")
    unlisted.write_bytes(b"x")
    assert manifest.resolve(str(unlisted)) == unlisted  # not listed: taken as is
    own.write_bytes(b"weights" * 9)
    with pytest.raises(ForecasterError, match=r"best\.pt: 63 bytes, the manifest says 70"):
        manifest.resolve(str(own))


@pytest.mark.parametrize(
    ("text", "message"),
    [("{not json", "not valid JSON"), ("[1, 2]", "expected an object"), ('{"m.pt": 3}', "entry")],
)
def test_malformed_manifest_fails_naming_it(tmp_path: Path, text: str, message: str) -> None:
    (tmp_path / "m.pt").write_bytes(b"m")
    (tmp_path / manifest.MANIFEST).write_text(text)
    with pytest.raises(ForecasterError, match=rf"MANIFEST\.json: {message}"):
        manifest.verify(tmp_path / "m.pt")
