"""The settings of a soak run (``forecaster soak``), shared by the run and its report."""

from __future__ import annotations

from dataclasses import dataclass

from forecaster.errors import ForecasterError


@dataclass(frozen=True)
class SoakConfig:
    """Settings of a soak run.

    Attributes:
        streams: streams driven at once.
        rate_hz: frames per second of each stream.
        duration_s: how long the streams are driven.
        sample_every_s: period of RSS samples.
        window_s: length of the windows latency percentiles are reported for.
        warmup_s: RSS growth is measured from the first sample at or after this time.
        max_rss_growth_mb: most RSS growth (max - baseline) that passes.
        min_rate_fraction: least share of ``streams * rate_hz`` predictions per second
            (after warm-up) that passes.
        predictor: ``forecaster serve --predictor``.
        checkpoint: ``--checkpoint`` for ``predictor="model"``.
        runtime: ``--runtime`` for ``predictor="model"``.
        motion: frame recordings or Human3.6M ``.txt`` files; synthetic motion when empty.
        png: where to write the plot of RSS and latency; None for none.
    """

    streams: int = 32
    rate_hz: float = 25.0
    duration_s: float = 600.0
    sample_every_s: float = 5.0
    window_s: float = 60.0
    warmup_s: float = 10.0
    max_rss_growth_mb: float = 20.0
    min_rate_fraction: float = 0.95
    predictor: str = "model"  # the real service, as forecaster bench runs it
    checkpoint: str | None = "default"
    runtime: str = "onnx"
    motion: tuple[str, ...] = ()
    png: str | None = None

    def __post_init__(self) -> None:
        if self.streams < 1 or not self.rate_hz > 0 or not self.duration_s > 0:
            raise ForecasterError("soak: streams must be >= 1, rate and duration > 0")
        if not self.sample_every_s > 0 or not self.window_s > 0 or self.warmup_s < 0:
            raise ForecasterError("soak: sample-every and window must be > 0, warmup >= 0")
