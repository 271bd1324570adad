"""The worker's messages to ``forecaster estimate``, over the worker's stdout.

A message is a little-endian uint32 ``n``, ``n`` bytes of a JSON object (the header), then
the raw bytes of each array listed in ``header["arrays"]`` as ``[name, dtype, shape]``,
in that order. Header kinds (``header["kind"]``):

* ``ready``: the source is open and the model loaded; ``source`` (its description),
  ``fps`` (its frame rate);
* ``pose``: one frame with a person: ``index`` (frame number in the source), ``t_capture``
  (``time.time()`` when it was captured, or when a file's frame is due), ``estimate_s``
  (the estimator's time for it); arrays ``world`` (33, 4) float32 (MediaPipe world
  landmarks x, y, z in m, and visibility), ``pixels`` (33, 2) float32 (image landmarks in
  pixels of ``image``), and ``image`` (H, W, 3) uint8 BGR where the worker sends frames;
* ``nopose``: a frame without a person: ``index``, ``t_capture``, ``estimate_s``, ``image``;
* ``end``: the source is exhausted: ``frames`` (estimated), ``skipped`` (left out to keep
  the source's pace);
* ``error``: ``message``, one line for the user; the worker then exits.

Standard library and numpy only: this module runs in both environments.
"""

from __future__ import annotations

import json
import struct
from typing import IO, Any

import numpy as np

_LENGTH = struct.Struct("<I")
MAX_HEADER_BYTES = 1 << 16


class ChannelClosed(Exception):
    """The stream ended (the worker exited) before a whole message was read."""


def write_message(sink: IO[bytes], header: dict[str, Any], **arrays: np.ndarray) -> None:
    """Write one message and flush."""
    listed = {name: np.ascontiguousarray(value) for name, value in arrays.items()}
    header = {**header, "arrays": [[k, v.dtype.str, list(v.shape)] for k, v in listed.items()]}
    raw = json.dumps(header).encode()
    sink.write(_LENGTH.pack(len(raw)) + raw)
    for value in listed.values():
        sink.write(value.tobytes())
    sink.flush()


def _read_exactly(source: IO[bytes], size: int) -> bytes:
    data = source.read(size)
    if data is None or len(data) < size:
        raise ChannelClosed
    return data


def read_message(source: IO[bytes]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """Read one message: its header and arrays.

    Raises:
        ChannelClosed: the stream ended first.
        ValueError: the bytes are not a message.
    """
    (size,) = _LENGTH.unpack(_read_exactly(source, _LENGTH.size))
    if size > MAX_HEADER_BYTES:
        raise ValueError(f"message header of {size} bytes")
    header = json.loads(_read_exactly(source, size))
    arrays = {}
    for name, dtype, shape in header.pop("arrays", []):
        kind = np.dtype(dtype)
        count = int(np.prod(shape, dtype=np.int64))
        arrays[name] = np.frombuffer(_read_exactly(source, count * kind.itemsize), kind).reshape(
            shape
        )
    return header, arrays
