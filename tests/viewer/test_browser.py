"""The page in a real browser, against a real service and a real replay.

Headless Chromium (Debian's ``chromium`` and ``chromium-driver``, installed by
``make browser``, which ``make test`` runs) driven by Selenium: the page loads, the canvas
shows a skeleton, a stream is selected, an action and a chain override are set from the
control panel and the revision the predictions then report appears. The screenshot goes to
``tmp_path``; to regenerate the one in the docs::

    FORECASTER_VIEWER_SCREENSHOT=docs/viewer.png python -m pytest tests/viewer/test_browser.py

Without Chromium the test is skipped, except under CI (``CI`` set), where it fails.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest

from forecaster.resources import DEMO_CLIP
from tests.pipeline_harness import endpoint_args, running_service, tcp_endpoints

REPO = Path(__file__).resolve().parents[2]
SCREENSHOT_ENV = "FORECASTER_VIEWER_SCREENSHOT"
WAIT_S = 30.0
WINDOW = (1500, 1000)

# pixels of the skeleton canvas drawn opaque and bright: bones and joints, not the floor grid
COUNT_SKELETON_PIXELS = """
const canvas = document.getElementById('skeleton');
const data = canvas.getContext('2d').getImageData(0, 0, canvas.width, canvas.height).data;
let count = 0;
for (let i = 0; i < data.length; i += 4) {
  if (data[i + 3] === 255 && Math.max(data[i], data[i + 1], data[i + 2]) > 150) count++;
}
return count;
"""


def _driver():
    chromium, driver = shutil.which("chromium"), shutil.which("chromedriver")
    if chromium is None or driver is None:
        message = "headless Chromium not installed: run 'make browser'"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    webdriver = pytest.importorskip("selenium.webdriver")
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"):
        options.add_argument(flag)
    options.add_argument(f"--window-size={WINDOW[0]},{WINDOW[1]}")
    return webdriver.Chrome(service=Service(driver), options=options)


@contextmanager
def _process(command: list[str], log: Path) -> Iterator[subprocess.Popen]:
    with log.open("w") as sink:
        process = subprocess.Popen(command, cwd=REPO, stdout=sink, stderr=subprocess.STDOUT)
    try:
        yield process
    finally:
        process.terminate()
        try:
            process.wait(5)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(5)


def _viewer_url(log: Path, process: subprocess.Popen) -> str:
    deadline = time.monotonic() + WAIT_S
    while "ready" not in log.read_text():
        assert process.poll() is None and time.monotonic() < deadline, log.read_text()
        time.sleep(0.05)
    return re.search(r"http://\S+", log.read_text()).group(0)


def _wait(driver, condition, what: str):
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, WAIT_S, poll_frequency=0.1).until(
        lambda d: condition(d), message=f"waited {WAIT_S} s for {what}"
    )


def _applied_revision(driver) -> int:
    """Wait for the panel to say which revision the predictions now report."""
    text = _wait(
        driver,
        lambda d: re.search(r"now report revision (\d+)", d.find_element("id", "applied").text),
        "the new revision in the predictions",
    )
    return int(text.group(1))


def test_the_page_shows_skeletons_and_controls_a_real_service(tmp_path: Path) -> None:
    from selenium.webdriver.support.ui import Select

    driver = _driver()
    endpoints = tcp_endpoints()
    flags = endpoint_args(endpoints)
    python = [sys.executable, "-m", "forecaster.cli"]
    replay = [*python, "replay", str(DEMO_CLIP), str(DEMO_CLIP), "--loop"]
    replay += ["--stream", "subject", "--stream", "second", *flags]
    view = [*python, "view", "--http", "127.0.0.1:0", *flags]
    view_log = tmp_path / "view.log"
    try:
        with (
            running_service(tmp_path, endpoints, {}, predictor="model"),
            _process(replay, tmp_path / "replay.log"),
            _process(view, view_log) as viewer,
        ):
            driver.get(_viewer_url(view_log, viewer))
            row = '#streams tr[data-stream="second"]'
            _wait(driver, lambda d: d.find_elements("css selector", row), "the stream list")
            driver.find_element("css selector", row).click()
            selected = lambda d: d.find_element("id", "selected-name").text  # noqa: E731
            _wait(driver, lambda d: selected(d) == "second", "the selection")
            _wait(driver, lambda d: int(d.execute_script(COUNT_SKELETON_PIXELS)) > 300, "skeleton")

            Select(driver.find_element("id", "action")).select_by_value("sittingdown")
            driver.find_element("id", "set-action").click()
            revision = _applied_revision(driver)
            assert "service: ok set_action" in driver.find_element("id", "reply").text
            assert f"revision {revision}" in driver.find_element("id", "reply").text

            Select(driver.find_element("id", "chain")).select_by_value("left_arm")
            Select(driver.find_element("id", "chain-action")).select_by_value("phoning")
            driver.find_element("id", "override").click()
            assert _applied_revision(driver) == revision + 1
            cells = lambda d: d.find_element("css selector", row).text  # noqa: E731
            _wait(driver, lambda d: "left_arm→phoning" in cells(d), "the override in the list")
            assert "override: phoning" in driver.find_element("id", "legend").text
            assert "sittingdown" in cells(driver)
            time.sleep(3.0)  # some latency history for the plot in the screenshot
            shot = tmp_path / "viewer.png"
            driver.save_screenshot(str(shot))
            assert shot.stat().st_size > 10_000
            if os.environ.get(SCREENSHOT_ENV):
                shutil.copyfile(shot, os.environ[SCREENSHOT_ENV])
            assert viewer.poll() is None
    finally:
        driver.quit()
    assert "Traceback" not in view_log.read_text()
