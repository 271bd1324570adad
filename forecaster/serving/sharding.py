"""Scale-out: which of N ``forecaster serve`` instances serves a stream.

The rule (``docs/protocol.md``, *Scale-out*): stream ``s`` belongs to shard
``zlib.crc32(s.encode("ascii")) % N``. Every instance (``serve --shard K/N``) receives
every frame, because ZeroMQ subscriptions match topic prefixes and cannot express a hash,
and drops the frames of other shards by their topic alone, before decoding: no echo, no
error report, no state. A message whose topic names no valid stream (reported as
``error.*``) belongs to shard 0, so every frame and every report is answered exactly once.
"""

from __future__ import annotations

import re
import zlib
from dataclasses import dataclass

from forecaster.errors import ForecasterError
from forecaster.net.wire import STREAM_ID

_SPEC = re.compile(r"(\d+)/(\d+)")


def shard_of(stream: str, count: int) -> int:
    """The shard (0 .. count-1) that serves ``stream``."""
    return zlib.crc32(stream.encode("ascii")) % count


@dataclass(frozen=True)
class Shard:
    """This instance's share of the streams: shard ``index`` of ``count``.

    Attributes:
        index: K, from 0.
        count: N, the number of instances.
    """

    index: int = 0
    count: int = 1

    def __post_init__(self) -> None:
        if self.count < 1 or not 0 <= self.index < self.count:
            raise ForecasterError(f"shard must be K/N with 0 <= K < N, got {self}")

    @classmethod
    def parse(cls, spec: str) -> Shard:
        """``"K/N"`` -> ``Shard(K, N)``.

        Raises:
            ForecasterError: not of that form, or K out of range.
        """
        match = _SPEC.fullmatch(spec.strip())
        if match is None:
            raise ForecasterError(f"--shard must be K/N (e.g. 0/2), got {spec!r}")
        return cls(int(match.group(1)), int(match.group(2)))

    def owns(self, stream: str) -> bool:
        """Whether this instance serves ``stream``."""
        return self.count == 1 or shard_of(stream, self.count) == self.index

    def owns_topic(self, topic: bytes) -> bool:
        """Whether this instance answers a frame message with this topic (part 0)."""
        if self.count == 1:
            return True
        _, _, named = bytes(topic).partition(b".")  # as the service attributes errors
        try:
            stream = named.decode("ascii")
        except UnicodeDecodeError:
            stream = ""
        if not STREAM_ID.fullmatch(stream):
            return self.index == 0  # unattributable: shard 0 reports it
        return zlib.crc32(named) % self.count == self.index

    def __str__(self) -> str:
        return f"{self.index}/{self.count}"
