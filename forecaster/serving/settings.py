"""``StreamConfig``: every setting of the streaming service, frozen and passed explicitly.

A JSON file may override any field (``forecaster serve --config FILE``); unknown keys are
rejected with a message naming the key, and ``limits`` is a nested object of
:class:`~forecaster.net.wire.WireLimits` fields.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from forecaster.config_files import read_json_file, replace_fields
from forecaster.data.proportions import PROPORTION_MODES
from forecaster.errors import ForecasterError
from forecaster.net.endpoints import DEFAULT_ENDPOINTS, DEFAULT_SOCKET_HWM, Endpoints
from forecaster.net.server_sockets import DEFAULT_MAX_TRANSPORT_BYTES
from forecaster.net.spin import SpinConfig
from forecaster.net.wire import DEFAULT_LAYOUT, WireLimits
from forecaster.serving.input_filter import OneEuroConfig


@dataclass(frozen=True)
class StreamConfig:
    """Settings of ``forecaster serve`` and the defaults every pipeline shares.

    Attributes:
        layout: skeleton layout the service predicts; frames must use it.
        buffer_frames: frames at ``rate_hz`` the predictor observes.
        horizon: frames predicted per input frame.
        rate_hz: the model's frame rate; input is resampled to it.
        interpolate_gap_s: capture-time gaps up to this are filled by linear interpolation.
        reset_gap_s: gaps up to this (and above ``interpolate_gap_s``) are filled by holding
            the last pose until the frame before the new one; longer gaps reset the
            stream's buffer.
        silence_timeout_s: a stream with no accepted frame for this long (wall clock) is
            dropped.
        max_streams: most streams served at once; frames of further streams are rejected.
        time_tolerance_s: capture times this close to a resampling instant are used as
            they are, so input at the model's rate passes through unchanged.
        frames_endpoint: where the service binds its frame input (SUB).
        predictions_endpoint: where the service binds its output (PUB).
        control_endpoint: where the service binds its control socket (ROUTER, for REQ).
        socket_hwm: ZeroMQ high-water mark of the frame input and the output.
        max_transport_bytes: ZeroMQ ``MAXMSGSIZE`` of the frame and control sockets: a
            peer sending a larger part is disconnected by ZeroMQ (it reconnects) with no
            error report; this only guards memory. ``limits`` reports smaller excesses.
        max_drain_messages: most frame messages read per tick before predicting.
        poll_interval_s: longest sleep between housekeeping passes (silence timeouts).
        batch_gap_s: after a frame, while other ready streams have none yet, the serve
            loop waits this long for more before predicting, so frames captured together
            (a burst of streams on one clock) share one batched inference instead of
            queueing behind each other's.
        batch_max_wait_s: the longest it gathers a burst after its first frame.
        spin_lead_s: the serve loop stops blocking this long before a stream's next frame
            is due and polls without sleeping until it comes (``forecaster.net.spin``: saves
            the kernel wake-up; on 2 cores the gain was within the noise, README); 0
            (the default) never spins.
            Worth it only with a core to spare: on a 2-core machine that also runs the
            sender and the subscriber, the spinning core is one they lack, and the
            1-stream p99 rose from ~10 to 12-14 ms in two of four spinning A/B runs.
        spin_late_s: how long after a frame was due the loop keeps spinning for it.
        spin_budget: most spinning as a share of wall-clock time (per second); beyond it
            the loop blocks as if ``spin_lead_s`` were 0.
        input_filter_enabled: filter every stream's incoming joints with the 1€ filter
            (``forecaster.serving.input_filter``; per coordinate, by capture time) before
            buffering them. Off by default: on clean (mocap) input it doubles the 80 ms
            error, and the shipped default smooths jittered input itself; with it, the
            filter helps only on very noisy input (about 20 mm of jitter), while a model
            without an input smoother gains from it from about 5 mm on
            (docs/robustness.md).
        input_filter_min_cutoff_hz: the filter's cutoff at rest (Hz; tuned on S11, see
            docs/robustness.md).
        input_filter_beta: cutoff gained per mm/s of joint speed (tuned on S11).
        input_filter_d_cutoff_hz: cutoff of the filter's speed estimate (Hz).
        normalize_proportions: before each forecast, bring every window's chains to the
            model's bone lengths (``forecaster.data.proportions``: one factor per chain and
            window, so jitter is not accumulated along the limbs). ``off`` (the default: a
            stream's skeleton goes to the model as sent), ``model`` (the forecast keeps the
            model's proportions) or ``stream`` (each chain's factor is applied to the
            forecast again, so it has the stream's proportions). Input with the model's
            proportions (mocap, the camera pipeline's retargeted poses) passes unchanged
            either way (docs/robustness.md). A model can carry the same stage itself
            (``model.normalize_proportions``, inside the model call, after this one; the
            shipped ``default`` does): ``off`` here leaves it to the model, and ``stream``
            gives such a model's forecasts the stream's proportions back.
        stats_window: latencies kept for the percentiles of ``stats``.
        default_transition_frames: ``set_action``'s transition when a request gives none.
        limits: decoder limits for frames and control requests.
    """

    layout: str = DEFAULT_LAYOUT
    buffer_frames: int = 25
    horizon: int = 25
    rate_hz: float = 25.0
    interpolate_gap_s: float = 0.2
    reset_gap_s: float = 0.5
    silence_timeout_s: float = 2.0
    max_streams: int = 64
    time_tolerance_s: float = 1e-4
    frames_endpoint: str = DEFAULT_ENDPOINTS.frames
    predictions_endpoint: str = DEFAULT_ENDPOINTS.predictions
    control_endpoint: str = DEFAULT_ENDPOINTS.control
    socket_hwm: int = DEFAULT_SOCKET_HWM
    max_transport_bytes: int = DEFAULT_MAX_TRANSPORT_BYTES
    max_drain_messages: int = 10_000
    poll_interval_s: float = 0.05
    batch_gap_s: float = 0.0005
    batch_max_wait_s: float = 0.003
    spin_lead_s: float = 0.0
    spin_late_s: float = 0.002
    spin_budget: float = 0.1
    input_filter_enabled: bool = False
    input_filter_min_cutoff_hz: float = 0.5
    input_filter_beta: float = 0.002
    input_filter_d_cutoff_hz: float = 1.0
    normalize_proportions: str = "off"
    stats_window: int = 2000
    default_transition_frames: int = 10
    limits: WireLimits = field(default_factory=WireLimits)

    def __post_init__(self) -> None:
        for name in (
            "buffer_frames",
            "horizon",
            "max_streams",
            "socket_hwm",
            "max_transport_bytes",
            "max_drain_messages",
        ):
            if getattr(self, name) < 1:
                raise ForecasterError(f"StreamConfig.{name} must be >= 1")
        for name in (
            "batch_gap_s",
            "batch_max_wait_s",
            "spin_lead_s",
            "spin_late_s",
            "input_filter_beta",
        ):
            if getattr(self, name) < 0:
                raise ForecasterError(f"StreamConfig.{name} must be >= 0")
        for name in (
            "rate_hz",
            "interpolate_gap_s",
            "silence_timeout_s",
            "poll_interval_s",
            "input_filter_min_cutoff_hz",
            "input_filter_d_cutoff_hz",
        ):
            if not getattr(self, name) > 0:
                raise ForecasterError(f"StreamConfig.{name} must be > 0")
        if self.normalize_proportions not in PROPORTION_MODES:
            raise ForecasterError(
                "StreamConfig.normalize_proportions must be one of "
                f"{', '.join(PROPORTION_MODES)}, got {self.normalize_proportions!r}"
            )
        if not 0 <= self.spin_budget <= 1:
            raise ForecasterError("StreamConfig.spin_budget must be in [0, 1]")
        if self.interpolate_gap_s < self.frame_period_s:
            raise ForecasterError("StreamConfig.interpolate_gap_s must be >= one frame period")
        if self.reset_gap_s < self.interpolate_gap_s:
            raise ForecasterError("StreamConfig.reset_gap_s must be >= interpolate_gap_s")
        if not 0 <= self.time_tolerance_s < 0.5 / self.rate_hz:
            raise ForecasterError("StreamConfig.time_tolerance_s must be in [0, half a frame)")
        if self.stats_window < 1 or not 0 <= self.default_transition_frames <= self.horizon:
            raise ForecasterError(
                "StreamConfig.stats_window must be >= 1 and "
                "default_transition_frames in [0, horizon]"
            )

    @property
    def frame_period_s(self) -> float:
        """Seconds between model frames."""
        return 1.0 / self.rate_hz

    @property
    def spin(self) -> SpinConfig:
        """The serve loop's busy-polling settings."""
        return SpinConfig(self.spin_lead_s, self.spin_late_s, self.spin_budget)

    @property
    def input_filter(self) -> OneEuroConfig:
        """The input filter's settings."""
        return OneEuroConfig(
            self.input_filter_enabled,
            self.input_filter_min_cutoff_hz,
            self.input_filter_beta,
            self.input_filter_d_cutoff_hz,
        )


def stream_config_from_dict(values: dict[str, Any]) -> StreamConfig:
    """Build a config from the defaults and a (possibly nested) dict of overrides."""
    return replace_fields(StreamConfig(), values, "stream config")


def load_stream_config(path: str | Path) -> StreamConfig:
    """Read a JSON object of :class:`StreamConfig` overrides from ``path``."""
    return replace_fields(StreamConfig(), read_json_file(path, "stream config"), str(path))


def service_endpoints(config: StreamConfig) -> Endpoints:
    """The endpoints a service with ``config`` binds (command-line flags aside)."""
    return Endpoints(config.frames_endpoint, config.predictions_endpoint, config.control_endpoint)
