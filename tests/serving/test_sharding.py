"""Scale-out: streams sharded over serve instances by crc32(stream id) % N, each served once."""

from __future__ import annotations

import time
from collections import Counter, defaultdict

import numpy as np
import pytest

from forecaster.data.skeleton import LAYOUTS, layout_size
from forecaster.errors import ForecasterError
from forecaster.net.client import ControlClient, FramePublisher, PredictionSubscriber
from forecaster.net.wire import ERROR, FRAME, PRED, ErrorReport, Frame, Prediction, encode_frame
from forecaster.serving.predictors import make_stream_predictor
from forecaster.serving.service import ForecastService
from forecaster.serving.settings import StreamConfig
from forecaster.serving.sharding import Shard, shard_of
from tests.pipeline_harness import running_service, tcp_endpoints

SIZES = {name: layout_size(name) for name in LAYOUTS}
POSE = np.zeros((17, 3), np.float32)


def names_for(shard: int, count: int, n: int, prefix: str = "cam") -> list[str]:
    """The first ``n`` ids ``prefix<i>`` that belong to ``shard`` of ``count``."""
    found, index = [], 0
    while len(found) < n:
        if shard_of(f"{prefix}{index}", count) == shard:
            found.append(f"{prefix}{index}")
        index += 1
    return found


def test_parse_and_reject():
    assert Shard.parse("1/3") == Shard(1, 3) and str(Shard(1, 3)) == "1/3"
    assert Shard() == Shard.parse("0/1")
    for bad in ("3/3", "1", "a/b", "-1/2", "0/0"):
        with pytest.raises(ForecasterError, match="K/N|shard"):
            Shard.parse(bad)


def test_the_rule_is_crc32_of_the_stream_id():
    import zlib

    for stream in ("cam0", "s031", "a-b_C"):
        assert shard_of(stream, 5) == zlib.crc32(stream.encode()) % 5


@pytest.mark.parametrize("count", [1, 2, 3, 7])
def test_every_topic_has_exactly_one_owner(count):
    shards = [Shard(index, count) for index in range(count)]
    topics = [f"frame.s{i:03d}".encode() for i in range(200)]
    topics += [b"", b"frame.", b"frame.bad id!", b"\xff\xfe", b"pred.cam0", b"frame.x" * 20]
    for topic in topics:
        assert sum(shard.owns_topic(topic) for shard in shards) == 1, topic
    assert Shard(0, count).owns_topic(b"frame.bad id!")  # unattributable: shard 0


def test_services_split_streams_without_sockets():
    config = StreamConfig(buffer_frames=3)
    services = [
        ForecastService(
            config,
            make_stream_predictor("zero-velocity", None, "torch", "h36m17"),
            SIZES,
            Shard(index, 2),
        )
        for index in range(2)
    ]
    streams = [f"s{i}" for i in range(12)]
    for step in range(4):
        for stream in streams:
            parts = encode_frame(Frame(stream, step, 100.0 + 0.04 * step, POSE, "h36m17"))
            answers = [service.ingest(parts, time.time(), time.monotonic()) for service in services]
            assert sum(bool(answer) for answer in answers) == 1
    for index, service in enumerate(services):
        assert set(service.streams) == {s for s in streams if shard_of(s, 2) == index}
        assert service.other_shards == 4 * (len(streams) - len(service.streams))
        assert service.status(time.monotonic())["shard"] == f"{index}/2"
    predicted = [len(service.predict(time.monotonic())) for service in services]
    assert sum(predicted) == len(streams)


def _connect(publisher, subscribers, probes, expected) -> None:
    """Publish probe frames until each subscriber has seen the echoes it should see."""
    deadline = time.monotonic() + 15.0
    seen = [set() for _ in subscribers]
    while time.monotonic() < deadline:
        for probe in probes:
            publisher.publish(probe, POSE, time.time())
        time.sleep(0.02)
        for index, subscriber in enumerate(subscribers):
            while (message := subscriber.receive(0.0)) is not None:
                if isinstance(message, Frame) and message.stream in probes:
                    seen[index].add(message.stream)
        if seen == expected:
            return
    raise AssertionError(f"probes not echoed: {seen}")


@pytest.mark.slow
def test_two_instances_serve_each_stream_exactly_once(tmp_path):
    streams = names_for(0, 2, 3) + names_for(1, 2, 3)
    probes = [names_for(shard, 2, 1, "probe")[0] for shard in range(2)]
    ends = [tcp_endpoints(), tcp_endpoints()]
    kinds = (PRED, ERROR, FRAME)
    with (
        running_service(tmp_path / "a", ends[0], {}, "zero-velocity", ["--shard", "0/2"]),
        running_service(tmp_path / "b", ends[1], {}, "zero-velocity", ["--shard", "1/2"]),
        FramePublisher([e["frames"] for e in ends]) as publisher,
        PredictionSubscriber([e["predictions"] for e in ends], kinds=kinds) as both,
        PredictionSubscriber(ends[0]["predictions"], kinds=kinds) as only_a,
        PredictionSubscriber(ends[1]["predictions"], kinds=kinds) as only_b,
    ):
        subscribers = [both, only_a, only_b]
        _connect(publisher, subscribers, probes, [set(probes), {probes[0]}, {probes[1]}])
        t0 = time.time()
        for step in range(40):
            for stream in streams:
                publisher.publish(stream, POSE + step, t0 + 0.04 * step, seq=step)
            time.sleep(0.004)
        publisher.publish(streams[-1], np.zeros((16, 3), np.float32), t0 + 10.0, seq=99)
        time.sleep(0.5)
        received: list[list] = [[], [], []]
        for index, subscriber in enumerate(subscribers):
            while (message := subscriber.receive(0.2)) is not None:
                if message.stream not in probes:
                    received[index].append(message)
        statuses = []
        for end in ends:
            with ControlClient(end["control"], timeout_s=3.0) as control:
                statuses.append(control.request("status")["state"])

    def predicted(messages) -> set[str]:
        return {m.stream for m in messages if isinstance(m, Prediction)}

    by_instance = [predicted(received[1]), predicted(received[2])]
    assert by_instance[0] == set(names_for(0, 2, 3)) and by_instance[1] == set(names_for(1, 2, 3))
    assert predicted(received[0]) == set(streams)
    keys = Counter((type(m).__name__, m.stream, m.seq) for m in received[0])
    assert max(keys.values()) == 1, "a message arrived twice"
    frames = defaultdict(int)
    for message in received[0]:
        if isinstance(message, Frame):
            frames[message.stream] += 1
    assert all(frames[stream] == 40 for stream in streams)
    errors = [m for m in received[0] if isinstance(m, ErrorReport)]
    assert [(e.stream, e.code) for e in errors] == [(streams[-1], "wrong_joint_count")]
    for index, status in enumerate(statuses):
        assert status["shard"] == f"{index}/2"
        assert set(status["streams"]) <= set(names_for(index, 2, 3)) | set(probes)
        assert status["other_shard_frames"] > 0


def test_clients_take_a_list_of_shards_and_serve_binds_one(capsys):
    from forecaster.errors import ForecasterError
    from forecaster.net.endpoints import endpoint_list
    from pipelines import serve

    assert endpoint_list("tcp://a:1, tcp://b:2") == ["tcp://a:1", "tcp://b:2"]
    assert endpoint_list("tcp://a:1") == ["tcp://a:1"]
    with pytest.raises(ForecasterError, match="empty endpoint"):
        endpoint_list("tcp://a:1,,tcp://b:2")
    both = "tcp://127.0.0.1:5590,tcp://127.0.0.1:5591"
    assert serve.main(["--predictor", "zero-velocity", "--frames", both]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "binds one frames endpoint" in err[0]
