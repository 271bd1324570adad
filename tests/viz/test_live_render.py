"""The stream renderer: seconds since the first frame, lead-time legend, optional caption."""

import numpy as np

from forecaster.net.wire import Frame, Prediction
from forecaster.viz import render
from forecaster.viz.live_render import CAPTION_COLOR, StreamRenderer
from tests.viz.test_render import poses


def _messages(t: float) -> tuple[Frame, Prediction]:
    pose = poses("h36m17", 26)
    frame = Frame("s", 0, t, pose[0].astype(np.float32))
    pred = Prediction(
        "s", 0, 0, t, t, t, 25.0, "tiny", {"action": "sittingdown"}, 0,
        pose[1:].astype(np.float32),
    )  # fmt: skip
    return frame, pred


def _has_colour(image: np.ndarray, colour: tuple[int, int, int], rows: slice) -> bool:
    return bool(np.any(np.all(image[rows] == colour, axis=-1)))


def test_frames_show_seconds_lead_times_and_the_caption():
    frame, pred = _messages(100.0)
    renderer = StreamRenderer(None, stream="s")
    renderer.feed(pred, 100.01)
    first = renderer.feed(frame, 100.0)
    later = renderer.feed(frame, 102.5, caption="set_action sittingdown at 2.0 s")
    assert first is not None and later is not None
    legend = slice(first.shape[0] - 24, first.shape[0])
    for rank in range(4):  # a swatch of every ghost's colour in the legend
        assert _has_colour(first, render.ghost_color(rank, 4), legend)
    caption_rows = slice(first.shape[0] - 60, first.shape[0] - 30)
    assert not _has_colour(first, CAPTION_COLOR, caption_rows)
    assert _has_colour(later, CAPTION_COLOR, caption_rows)
    assert np.any(first[:60, :150] != later[:60, :150])  # "t = 0.0 s" became "t = 2.5 s"
