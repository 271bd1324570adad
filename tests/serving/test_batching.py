"""The serve loop gathers a burst of frames from several streams into one batch."""

from __future__ import annotations

import dataclasses
import threading
import time

import numpy as np
import zmq

from forecaster.net.server_sockets import FrameInput
from forecaster.net.wire import Frame, encode_frame
from forecaster.serving.batching import gather_burst
from forecaster.serving.service import ForecastService
from forecaster.serving.settings import StreamConfig
from tests.serving.test_service import SIZES, Recorder


def test_a_late_frame_of_the_same_tick_joins_the_batch() -> None:
    config = dataclasses.replace(
        StreamConfig(), batch_gap_s=5.0, batch_max_wait_s=5.0, frames_endpoint="tcp://127.0.0.1:0"
    )
    service = ForecastService(config, Recorder(), SIZES)
    context = zmq.Context()
    frames = FrameInput(context, "tcp://127.0.0.1:0")
    publisher = context.socket(zmq.PUB)
    publisher.setsockopt(zmq.LINGER, 0)
    publisher.connect(frames.endpoint)
    joints = np.zeros((17, 3), np.float32)
    try:
        while not frames.socket.poll(50):  # until the subscription reaches the publisher
            publisher.send_multipart([b"probe"])
        while frames.socket.poll(50):
            frames.socket.recv_multipart()
        for seq in range(25):  # fill both buffers, then predict them once
            for stream in ("a", "b"):
                publisher.send_multipart(encode_frame(Frame(stream, seq, seq * 0.04, joints)))
        deadline, echoes = time.monotonic() + 10, []
        while sum(s.frames for s in service.streams.values()) < 50:
            assert time.monotonic() < deadline, "frames did not arrive"
            echoes += gather_burst(service, frames.drain)
        # every frame comes back as its echo, for the loop to publish after the predictions
        assert len(echoes) == 50 and all(e[0].startswith(b"frame.") for e in echoes)
        service.predict(0.0)

        def late() -> None:
            time.sleep(0.05)
            publisher.send_multipart(encode_frame(Frame("b", 25, 1.0, joints)))

        publisher.send_multipart(encode_frame(Frame("a", 25, 1.0, joints)))
        sender = threading.Thread(target=late)
        sender.start()
        while not service.streams["a"].pending:
            gather_burst(service, frames.drain)  # returns at once while a's frame is in flight
        sender.join()
        assert service.streams["b"].pending == 1  # gather_burst waited for b's frame
        service.predict(0.0)
        assert len(service.predictor.calls[-1][0]) == 2
    finally:
        publisher.close()
        frames.close()
        context.term()
