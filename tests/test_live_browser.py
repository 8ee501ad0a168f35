"""The live page in a real browser: Debian's headless Chromium driven by Selenium
(chromium-driver), while the reference run is replayed at 12x real time by the logger
stand-in (graphmap.live.logger) into a directory that ``graphmap online --follow --serve``
follows. The logger starts once the page is connected, so that a slow start of the browser
cannot miss the slip. (The served --realtime replay is tested in tests/test_live_server.py.)

Asserts that the displayed chainage advances and that the slip alarm shows during the
simulated 96-102 s wheel slip (and only around it), then that the final verdict
arrives. Screenshots go to tmp_path; with GRAPHMAP_UPDATE_SCREENSHOT=1 also to
sample_runs/live/ (the README shows them).

Chromium missing: the test is skipped, saying why. .ci/run installs Debian's chromium and
chromium-driver when they are missing (and prints a warning when it cannot), so in CI it runs.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RUN = ROOT / "sample_runs" / "thesis-w-pipe" / "run-a-to-b"
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync")
SPEED = 12.0
SLIP_S = (96.0, 102.0)


def _need(what: str, ok: bool) -> None:
    if ok:
        return
    pytest.skip(f"{what} is not installed (apt-get install -y chromium chromium-driver; .ci/run does it)")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_http(url: str, proc: subprocess.Popen, timeout_s: float = 30.0) -> None:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        if proc.poll() is not None:
            raise AssertionError(f"graphmap exited early: {proc.stderr.read()}")
        try:
            urllib.request.urlopen(url + "state", timeout=1).read()
            return
        except OSError:
            time.sleep(0.05)
    raise AssertionError(f"{url} did not answer within {timeout_s} s")


OBSERVER_JS = """
window.__gm = {chainage: [], alarm: [], final: false};
const num = (id) => { const v = parseFloat(document.getElementById(id).textContent); return isFinite(v) ? v : null; };
const look = () => {
  const g = window.__gm, c = num("chainage");
  if (c !== null && g.chainage[g.chainage.length - 1] !== c) g.chainage.push(c);
  if (!document.getElementById("slip-alarm").hidden) {
    const t = num("time");
    if (g.alarm[g.alarm.length - 1] !== t) g.alarm.push(t);
  }
  g.final = document.getElementById("verdict").textContent.startsWith("final:");
};
look();
new MutationObserver(look).observe(document.body, {subtree: true, childList: true, characterData: true,
                                                   attributes: true});
"""


def _number(driver, element_id: str) -> float | None:
    text = driver.find_element("id", element_id).text.strip()
    try:
        return float(text)
    except ValueError:
        return None


def test_live_page_chainage_advances_and_slip_alarm_shows(tmp_path):
    _need("chromium", os.path.exists(CHROMIUM))
    _need("chromedriver", os.path.exists(CHROMEDRIVER))
    from selenium import webdriver  # in the [test] extra: missing is a broken install, not a skip
    from selenium.webdriver.chrome.service import Service

    profile = tempfile.mkdtemp(prefix="graphmap-chromium-")
    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in CHROMIUM_FLAGS:
        opts.add_argument(flag)
    opts.add_argument(f"--user-data-dir={profile}")
    opts.add_argument("--window-size=1500,1150")
    driver = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)  # first: it takes seconds to start
    port = _free_port()
    url = f"http://127.0.0.1:{port}/"
    run_dir = tmp_path / RUN.name
    config = tmp_path / "compass.yaml"  # the pipe's bearing at the entry pit by compass (README, Live view)
    config.write_text("online:\n  initial_heading_deg: 60.0\n  heading_sigma_deg: 5.0\n")
    proc = subprocess.Popen([sys.executable, "-m", "graphmap.cli", "online", str(run_dir), "--follow", "--out",
                             str(tmp_path / "out"), "--config", str(config), "--serve", f"127.0.0.1:{port}",
                             "--linger", "60", "--idle-timeout", "60", "--figure-workers", "0", "-q"],
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    writer = None
    try:
        _wait_http(url, proc)
        driver.get(url)
        t0 = time.monotonic()
        while driver.find_element("id", "connection").text != "live":
            assert time.monotonic() - t0 < 60, "the page did not connect to the event stream"
            time.sleep(0.1)
        # the page is up: now the logger starts writing the pass
        writer = subprocess.Popen([sys.executable, "-m", "graphmap.live.logger", str(RUN), str(run_dir), "--speed",
                                   str(SPEED), "--entry-at", "20", "--exit-at", "150"])
        # record, in the page, every displayed chainage and every moment the alarm is shown
        driver.execute_script(OBSERVER_JS)
        shot = False
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60:
            rec = driver.execute_script("return window.__gm;")
            if not shot and rec["alarm"]:
                driver.save_screenshot(str(tmp_path / "screenshot.png"))
                shot = True
            if rec["final"]:
                break
            time.sleep(0.05)
        rec = driver.execute_script("return window.__gm;")
        chain = [c for c in rec["chainage"] if c is not None]
        assert len(chain) >= 10 and chain[-1] > chain[0] + 20.0, f"displayed chainage did not advance: {chain}"
        assert all(b >= a for a, b in zip(chain, chain[1:])), "displayed chainage went backwards"
        shown_at = rec["alarm"]
        assert shown_at, "the slip alarm never showed"
        assert all(t is not None and SLIP_S[0] <= t <= SLIP_S[1] + 1.0 for t in shown_at), \
            f"slip alarm shown at t = {shown_at}, outside the simulated slip {SLIP_S}"
        assert shot
        # the final verdict
        t0 = time.monotonic()
        verdict = ""
        while time.monotonic() - t0 < 40 and not verdict.startswith("final:"):
            verdict = driver.find_element("id", "verdict").text
            time.sleep(0.2)
        assert verdict.startswith("final: PASS"), verdict
        time.sleep(0.5)  # the last plot redraw
        driver.save_screenshot(str(tmp_path / "screenshot-final.png"))
        if os.environ.get("GRAPHMAP_UPDATE_SCREENSHOT") == "1":
            dest = ROOT / "sample_runs" / "live"
            dest.mkdir(exist_ok=True)
            for name in ("screenshot.png", "screenshot-final.png"):
                shutil.copyfile(tmp_path / name, dest / name)
    finally:
        if driver is not None:
            driver.quit()
        shutil.rmtree(profile, ignore_errors=True)
        if writer is not None:
            writer.wait(timeout=60)
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # ends the --linger
        proc.wait(timeout=30)
    assert proc.returncode == 0, proc.stderr.read()
