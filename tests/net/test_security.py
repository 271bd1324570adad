"""Security: loopback-only binds, CurveZMQ keys and authentication, no pickle anywhere.

CurveZMQ is tested on tcp://127.0.0.1 with a real service process: authorized clients
work; a client with an unknown key, or none, receives nothing and reaches nothing.
Non-loopback binds cannot be tried here, so the policy is tested without binding.
"""

from __future__ import annotations

import json
import re
import stat
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from forecaster.errors import ForecasterError
from forecaster.net import keys
from forecaster.net.client import ControlClient, FramePublisher, PredictionSubscriber
from forecaster.net.endpoints import check_endpoint
from forecaster.net.keys import ClientKeys, create_keys, load_client_keys, load_server_keys
from forecaster.net.security import check_bind, is_loopback
from forecaster.net.wire import ERROR, FRAME, PRED, Prediction
from pipelines import control, listen, replay, serve
from tests.pipeline_harness import REPO, clients, endpoint_args, running_service, tcp_endpoints

CONFIG = {"poll_interval_s": 0.02}
QUIET_S = 1.5  # how long an unauthorized client is watched for getting anything
TEST_NET = "192.0.2.1"  # RFC 5737 documentation address: on no interface, never bound


@pytest.mark.parametrize(
    ("endpoint", "loopback"),
    [
        ("tcp://127.0.0.1:5570", True),
        ("tcp://127.3.2.1:*", True),
        ("tcp://localhost:5570", True),
        ("tcp://[::1]:5570", True),
        ("tcp://[::ffff:127.0.0.1]:5570", True),
        ("ipc:///tmp/forecaster.sock", True),
        ("inproc://frames", True),
        ("tcp://*:5570", False),
        ("tcp://0.0.0.0:5570", False),
        ("tcp://[::]:5570", False),
        (f"tcp://{TEST_NET}:5570", False),
        ("tcp://eth0:5570", False),
        ("ws://0.0.0.0:5570/frames", False),
        ("pgm://eth0;239.192.1.1:5555", False),
    ],
)
def test_loopback_detection(endpoint: str, loopback: bool) -> None:
    assert is_loopback(endpoint) is loopback


def test_bind_policy() -> None:
    local = ["tcp://127.0.0.1:5570", "ipc:///tmp/x"]
    exposed = [*local, "tcp://*:5571"]
    assert check_bind(local, curve=False, insecure=False) is None
    assert check_bind(exposed, curve=True, insecure=False) is None
    with pytest.raises(ForecasterError, match=r"refusing to bind tcp://\*:5571.*--curve-dir"):
        check_bind(exposed, curve=False, insecure=False)
    warning = check_bind(exposed, curve=False, insecure=True)
    assert warning is not None and "WARNING" in warning and "tcp://*:5571" in warning


@pytest.mark.parametrize(
    "endpoint",
    [
        "tcp://127.0.0.1:5570",
        "tcp://127.3.2.1:*",
        "tcp://localhost:5570",
        "tcp://[::1]:5570",
        "tcp://*:5570",
        "tcp://eth0:5570",
        "ipc:///tmp/forecaster.sock",
        "inproc://frames",
    ],
)
def test_endpoint_forms(endpoint: str) -> None:
    assert check_endpoint(endpoint) == endpoint


@pytest.mark.parametrize(
    "endpoint",
    ["127.0.0.1:35590", "tcp://127.0.0.1", "tcp://:5570", "tcp://127.0.0.1:x", "ipc://",
     "udp://127.0.0.1:5570", "tcp://a b:1", "tcp://127.0.0.1:70000"],
)  # fmt: skip
def test_malformed_endpoints_are_named_first(endpoint: str) -> None:
    with pytest.raises(ForecasterError, match=f"bad endpoint '{re.escape(endpoint)}'"):
        check_endpoint(endpoint)
    with pytest.raises(ForecasterError, match="bad endpoint") as caught:
        check_bind([endpoint], curve=False, insecure=False)  # not "not a loopback address"
    assert "loopback" not in str(caught.value)


@pytest.mark.parametrize(
    ("main", "argv"),
    [
        (serve.main, ["--frames", "127.0.0.1:35590", "--predictor", "zero-velocity"]),
        (listen.main, ["--predictions", "tcp://127.0.0.1:5571,127.0.0.1:5572"]),
        (replay.main, ["--frames", "localhost:5570", "not-read.npz"]),
        (control.main, ["status", "--control", "127.0.0.1:5572"]),
    ],
)
def test_every_command_names_a_malformed_endpoint(main, argv, capsys) -> None:
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "bad endpoint" in err, err
    assert "tcp://HOST:PORT, ipc://PATH or inproc://NAME" in err and "loopback" not in err


def _serve_args(frames: str, *extra: str) -> list[str]:
    ends = tcp_endpoints()
    return [*endpoint_args({**ends, "frames": frames}), "--predictor", "zero-velocity", *extra]


def test_serve_refuses_non_loopback_without_curve(capsys: pytest.CaptureFixture) -> None:
    assert serve.main(_serve_args(f"tcp://{TEST_NET}:5570")) == 1
    err = capsys.readouterr().err
    assert "refusing to bind" in err and TEST_NET in err and "--insecure" in err


def test_serve_insecure_warns(monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture):
    def stop_before_binding(*args: object) -> None:
        raise ForecasterError("stopped before binding")

    monkeypatch.setattr(serve, "make_stream_predictor", stop_before_binding)
    assert serve.main(_serve_args(f"tcp://{TEST_NET}:5570", "--insecure")) == 1
    err = capsys.readouterr().err
    assert "WARNING: --insecure" in err and "stopped before binding" in err


def test_keys_command_writes_and_extends_a_key_folder(tmp_path: Path, capsys) -> None:
    out = tmp_path / "keys"
    assert keys.main(["--out", str(out)]) == 0
    for name in ("server.key", "server.key_secret", "client.key", "client.key_secret"):
        assert (out / name).is_file(), name
    assert (out / "authorized" / "client.key").read_bytes() == (out / "client.key").read_bytes()
    for secret in out.glob("*.key_secret"):
        assert stat.S_IMODE(secret.stat().st_mode) == 0o600
    server_key = (out / "server.key").read_bytes()
    assert keys.main(["--out", str(out)]) == 1  # the client exists
    assert "exists; use --force" in capsys.readouterr().err
    assert keys.main(["--out", str(out), "--client", "cam2"]) == 0
    assert (out / "server.key").read_bytes() == server_key  # kept
    assert sorted(p.name for p in (out / "authorized").iterdir()) == ["cam2.key", "client.key"]
    server, client = load_server_keys(out), load_client_keys(out, "cam2")
    assert client.server_public == server.public and len(client.secret) == 40
    assert keys.main(["--out", str(out), "--client", "server"]) == 1


def test_missing_keys_fail_clearly(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(ForecasterError, match=r"cannot read CurveZMQ key .*server\.key_secret"):
        load_server_keys(tmp_path)
    create_keys(tmp_path, ["a"])
    (tmp_path / "authorized" / "a.key").unlink()
    with pytest.raises(ForecasterError, match="no authorized client keys"):
        load_server_keys(tmp_path)
    assert control.main(["status", "--curve-dir", str(tmp_path / "none")]) == 1
    assert "cannot read CurveZMQ key" in capsys.readouterr().err


def _gets_nothing(subscriber: PredictionSubscriber) -> bool:
    deadline = time.monotonic() + QUIET_S
    while time.monotonic() < deadline:
        if subscriber.receive(0.1) is not None:
            return False
    return True


def _intruder_is_shut_out(endpoints: dict[str, str], curve: ClientKeys | None, good) -> None:
    """Publish and subscribe without an authorized key while authorized traffic flows."""
    with (
        FramePublisher(endpoints["frames"], curve=curve) as publisher,
        PredictionSubscriber(
            endpoints["predictions"], kinds=(PRED, FRAME, ERROR), curve=curve
        ) as subscriber,
        ControlClient(endpoints["control"], timeout_s=0.3, retries=0, curve=curve) as intruder,
    ):
        time.sleep(0.2)
        for seq in range(40):
            publisher.publish("intruder", np.zeros((17, 3), np.float32), 10.0 + seq * 0.04)
            good.publisher.publish("good", np.zeros((17, 3), np.float32), time.time() + 2)
            time.sleep(0.005)
        assert _gets_nothing(subscriber)
        with pytest.raises(ForecasterError, match="no reply"):
            intruder.request("status")
    status = good.control.request("status")["state"]
    assert "intruder" not in status["streams"] and not status["errors"]


def test_curve_admits_only_authorized_clients(tmp_path: Path) -> None:
    create_keys(tmp_path / "keys", ["client"])
    create_keys(tmp_path / "other", ["client"])  # a key pair the service never authorized
    allowed = load_client_keys(tmp_path / "keys")
    other = load_client_keys(tmp_path / "other")
    stranger = ClientKeys(other.public, other.secret, allowed.server_public)
    endpoints = tcp_endpoints()
    curve_args = ["--curve-dir", str(tmp_path / "keys")]
    with (
        running_service(tmp_path, endpoints, CONFIG, "zero-velocity", curve_args) as service,
        clients(endpoints, ["good"], curve=allowed) as good,
    ):
        assert "CurveZMQ" in service.output()
        start = time.time()
        for seq in range(30):  # a second of capture time fills the buffer
            good.publisher.publish("good", np.zeros((17, 3), np.float32), start + seq * 0.04)
            time.sleep(0.005)
        deadline = time.monotonic() + 5
        while not isinstance(message := good.subscriber.receive(0.5), Prediction):
            assert time.monotonic() < deadline, "no prediction for the authorized client"
        assert message.stream == "good"
        _intruder_is_shut_out(endpoints, stranger, good)  # a key the service does not know
        _intruder_is_shut_out(endpoints, None, good)  # plaintext
        cli = subprocess.run(
            [sys.executable, "-m", "pipelines.control", "status", *curve_args]
            + endpoint_args(endpoints),
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=30,
        )
        assert cli.returncode == 0, cli.stderr
        assert json.loads(cli.stdout)["state"]["model"] == "zero-velocity"


SOURCES = [*sorted((REPO / "forecaster").glob("*.py")), *sorted((REPO / "pipelines").glob("*.py"))]
BANNED = re.compile(
    r"pyobj|pickle\.loads?\(|pickle\.dumps?\(|marshal\.|allow_pickle\s*=\s*True|shelve|dill"
)


def test_no_pickle_on_the_wire_or_at_load() -> None:
    for path in SOURCES:
        text = path.read_text()
        assert not BANNED.search(text), f"{path.name}: {BANNED.search(text)}"
        for call in re.findall(r"torch\.load\([^)]*\)", text):
            assert "weights_only=True" in call, f"{path.name}: {call}"
        assert "msgpack.unpackb" not in text and (
            "msgpack.Unpacker" not in text or path.name == "wire.py"
        ), f"{path.name}: msgpack decoding outside wire.unpack (no limits)"
