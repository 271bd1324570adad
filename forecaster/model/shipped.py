"""Shipped model files by name, and their SHA-256 manifest.

The package ships named models in ``forecaster/assets/models`` (``default``: the
streaming model; ``benchmark``: the expmap model for the paper's tables), each listed
with its SHA-256 and size in ``MANIFEST.json`` beside them. Resolving a name checks the
file against the manifest, so a truncated or tampered file fails with a message naming
it instead of a crash deep inside torch or onnxruntime. A path to a file of one's own
is taken as is (and checked against a ``MANIFEST.json`` in its folder where one lists it).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from forecaster.errors import ForecasterError
from forecaster.resources import MODELS_DIR

MANIFEST = "MANIFEST.json"
NAMES: tuple[str, ...] = ("default", "benchmark")


def sha256(path: Path) -> str:
    """Hex SHA-256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def write_manifest(folder: Path = MODELS_DIR) -> dict[str, dict]:
    """(Re)write ``MANIFEST.json`` listing every model file of ``folder``."""
    entries = {
        p.name: {"sha256": sha256(p), "bytes": p.stat().st_size}
        for p in sorted(folder.iterdir())
        if p.suffix in (".pt", ".onnx")
    }
    (folder / MANIFEST).write_text(json.dumps(entries, indent=1) + "\n")
    return entries


def verify(path: Path) -> Path:
    """Check a file against the manifest of its folder, if that manifest lists it.

    Raises:
        ForecasterError: naming the file, when it is missing, or its size or SHA-256
            differs from the manifest's; naming the manifest when that is malformed.
    """
    if not path.is_file():
        raise ForecasterError(f"{path}: model file not found")
    manifest = path.parent / MANIFEST
    if not manifest.is_file():
        return path
    try:
        entries = json.loads(manifest.read_text())
    except (OSError, ValueError) as error:
        raise ForecasterError(f"{manifest}: not valid JSON: {error}") from None
    if not isinstance(entries, dict):
        raise ForecasterError(f"{manifest}: expected an object of file name -> entry")
    entry = entries.get(path.name)
    if entry is None:
        return path
    if not isinstance(entry, dict):
        raise ForecasterError(f"{manifest}: entry {path.name!r} is not an object")
    size = path.stat().st_size
    if size != entry.get("bytes"):
        raise ForecasterError(
            f"{path}: {size} bytes, the manifest says {entry.get('bytes')} "
            "(truncated or replaced file)"
        )
    if sha256(path) != entry.get("sha256"):
        raise ForecasterError(f"{path}: SHA-256 does not match {manifest} (tampered file)")
    return path


def resolve(name_or_path: str, suffix: str = ".pt") -> Path:
    """A shipped model name (``default``, ``benchmark``) or a path, checked.

    Args:
        name_or_path: a name from :data:`NAMES` or a file path.
        suffix: which file of a named model (``.pt`` checkpoint or ``.onnx`` graph).
    """
    if name_or_path in NAMES:
        path = MODELS_DIR / f"{name_or_path}{suffix}"
        if not path.is_file():
            raise ForecasterError(f"the shipped model {name_or_path!r} is missing: {path}")
    else:
        path = Path(name_or_path)
        if not path.is_file():
            raise ForecasterError(
                f"checkpoint {name_or_path!r} not found: give a path or one of: {', '.join(NAMES)}"
            )
    return verify(path)
