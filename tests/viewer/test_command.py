"""``forecaster view`` on the command line: the bind rule, bad flags, a real process."""

from __future__ import annotations

import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from forecaster import cli
from forecaster.errors import ForecasterError
from forecaster.viewer.command import check_http_bind, parse_http
from tests.pipeline_harness import free_port

REPO = Path(__file__).resolve().parents[2]


def test_http_addresses_parse() -> None:
    assert parse_http("127.0.0.1:8765") == ("127.0.0.1", 8765)
    assert parse_http("[::1]:0") == ("::1", 0)
    for bad in ("8765", "localhost:", "host:99999", ":80", "host:http"):
        with pytest.raises(ForecasterError, match="HOST:PORT"):
            parse_http(bad)


def test_only_loopback_is_served_without_insecure() -> None:
    for host in ("127.0.0.1", "localhost", "::1"):
        assert check_http_bind(host, 8765, insecure=False) is None
    for host in ("0.0.0.0", "192.168.1.20", "::", "example.org"):
        with pytest.raises(ForecasterError, match="not a loopback address"):
            check_http_bind(host, 8765, insecure=False)
        assert "WARNING: --insecure" in check_http_bind(host, 8765, insecure=True)


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--http", "0.0.0.0:0"], "refusing to serve the viewer on 0.0.0.0:0"),
        (["--http", "nowhere"], "--http must be HOST:PORT"),
        (["--fps", "0"], "--fps must be > 0"),
        (["--http", "127.0.0.1:0", "--predictions", "nonsense"], "bad endpoint 'nonsense'"),
    ],
)
def test_bad_input_is_one_line(argv: list[str], message: str, capsys) -> None:
    assert cli.main(["view", *argv]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and message in err and "Traceback" not in err


def test_a_viewer_process_serves_survives_garbage_and_stops_on_sigterm(tmp_path: Path) -> None:
    log = tmp_path / "view.log"
    endpoints = [f"tcp://127.0.0.1:{free_port()}" for _ in range(2)]
    command = [sys.executable, "-m", "forecaster.cli", "view", "--http", "127.0.0.1:0"]
    command += ["--predictions", endpoints[0], "--control", endpoints[1]]
    with log.open("w") as sink:
        process = subprocess.Popen(command, cwd=REPO, stdout=sink, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 30
        while "ready" not in log.read_text():
            assert process.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.05)
        url = log.read_text().split()[2]  # "forecaster view: http://127.0.0.1:PORT/ ..."
        host, port = url.removeprefix("http://").rstrip("/").split(":")
        for garbage in (b"\x16\x03\x01\x02\x00\x01\x00\x01\xfc\x03\x03", b"GET / HTTP/9.9\r\n\r\n"):
            with socket.create_connection((host, int(port)), timeout=5) as raw:
                raw.sendall(garbage)
                answer = raw.recv(200)
            assert answer.startswith(b"HTTP/1.") and b" 400 " in answer[:20], answer
        with urllib.request.urlopen(url, timeout=5) as page:
            assert b'id="skeleton"' in page.read()
        process.send_signal(signal.SIGTERM)
        assert process.wait(10) == 0
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(5)
    output = log.read_text()
    assert "stopped" in output and "Traceback" not in output, output
    assert "Error handling request from 127.0.0.1: HTTP 400: Bad status line" in output
