"""``forecaster listen`` with nothing to hear says once where it listens and what to check."""

from forecaster.net.processes import free_endpoint
from pipelines import listen


def test_silence_at_the_start_gets_one_hint_line(monkeypatch, capsys):
    monkeypatch.setattr(listen, "HINT_AFTER_S", 0.2)
    endpoint = free_endpoint()  # nothing publishes here
    argv = ["--predictions", endpoint, "--duration", "1.2", "--interval", "0.3"]
    assert listen.main(argv) == 0
    captured = capsys.readouterr()
    hints = [line for line in captured.err.splitlines() if "no predictions yet" in line]
    assert len(hints) == 1 and endpoint in hints[0] and "forecaster serve" in hints[0]
    assert "(no predictions)" in captured.out


def test_the_hint_goes_to_stderr_in_json_mode_too(monkeypatch, capsys):
    monkeypatch.setattr(listen, "HINT_AFTER_S", 0.2)
    argv = ["--predictions", free_endpoint(), "--duration", "0.8", "--json"]
    assert listen.main(argv) == 0
    captured = capsys.readouterr()
    assert captured.out == "" and "no predictions yet" in captured.err
