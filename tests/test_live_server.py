"""The live view's feed and server (graphmap.live), and graphmap online --serve on Ctrl-C:
the port can be bound again and no child process remains."""

from __future__ import annotations

import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from graphmap.live.feed import LiveFeed
from graphmap.live.server import DEFAULT_HOST, LiveServer, parse_address

ROOT = Path(__file__).resolve().parent.parent
RUN = ROOT / "sample_runs" / "thesis-w-pipe" / "run-a-to-b"


def _live(t, k, chainage, p, w=1.0, gnss=("entry",)):
    return SimpleNamespace(t_s=t, keyframe=k, chainage_m=chainage, p_n_m=np.asarray(p, float),
                           sigma_p_n_m=np.array([0.05, 0.04, 0.02]), v_n_m_per_s=np.array([0.3, 0.0, 0.0]),
                           update_time_s=0.015, robust_weight=w, robust_weight_min=w, relinearized=60, gnss=gnss)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _can_bind(port: int) -> bool:
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as any server (graphmap again) binds
        try:
            s.bind(("127.0.0.1", port))
            s.listen()
            return True
        except OSError:
            return False


def _children(pid: int) -> set[int]:
    """Every descendant of ``pid`` (from /proc)."""
    parents: dict[int, int] = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                parents[int(p.name)] = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    out, todo = set(), [pid]
    while todo:
        q = todo.pop()
        kids = {c for c, pp in parents.items() if pp == q}
        out |= kids
        todo.extend(kids)
    return out


def _alive(pid: int) -> bool:
    try:
        state = (Path("/proc") / str(pid) / "stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _wait_state(url: str, proc: subprocess.Popen, timeout_s: float = 30.0) -> dict:
    t0 = time.monotonic()
    while time.monotonic() - t0 < timeout_s:
        assert proc.poll() is None, proc.stderr.read()
        try:
            return json.loads(urllib.request.urlopen(url + "state", timeout=1).read())
        except OSError:
            time.sleep(0.05)
    raise AssertionError(f"{url} did not answer")


def test_parse_address_defaults_to_localhost():
    assert parse_address(None) == (DEFAULT_HOST, 8765) == ("127.0.0.1", 8765)
    assert parse_address("") == ("127.0.0.1", 8765)
    assert parse_address(":9000") == ("127.0.0.1", 9000)
    assert parse_address("0.0.0.0:8080") == ("0.0.0.0", 8080)
    assert parse_address("[::1]:8080") == ("::1", 8080)
    with pytest.raises(ValueError, match="port"):
        parse_address("host:http")


def test_feed_slip_alarm_band_and_verdicts():
    feed = LiveFeed("run", "replay")
    got = []
    feed.add_listener(got.append)
    feed.publish(_live(30.0, 30, 0.0, [0, 0, 0]))
    feed.publish(_live(31.0, 31, 0.3, [0.3, 0, 0]))
    pt = feed.points[-1]
    assert pt.band_left_en_m == pytest.approx((0.3, 0.08)) and pt.band_right_en_m == pytest.approx((0.3, -0.08))
    assert not feed.snapshot()["status"]["slip"]
    feed.publish(_live(32.0, 32, 0.6, [0.6, 0, 0], w=0.0))
    st = feed.snapshot()["status"]
    assert st["slip"] and st["recent_slip"] and st["rejected_s"] == 1.0
    assert st["level"] == "pending" and "exit fix not in yet" in st["verdict_so_far"]
    feed.publish(_live(33.0, 33, 0.9, [0.9, 0, 0], gnss=("entry", "exit")))
    st = feed.snapshot()["status"]
    assert not st["slip"] and st["level"] == "ok" and "on target" in st["verdict_so_far"]
    est = SimpleNamespace(method="fg-isam2", p_n_m=np.array([[0, 0, 0], [1.0, 0, 0]]),
                          sigma_p_n_m=np.full((2, 3), 0.01),
                          quality=SimpleNamespace(verdict="PASS", line=lambda: "quality: PASS"))
    feed.finish(est, "/out", "end marker")
    snap = feed.snapshot()
    assert snap["final"]["verdict"] == "PASS" and snap["final"]["length_m"] == 1.0
    assert snap["status"]["verdict_so_far"] == "final: PASS" and snap["status"]["ended"]
    assert [m["seq"] for m in got] == list(range(1, len(got) + 1))
    json.dumps(snap)  # JSON-safe (no NaN, no numpy)


def test_server_page_assets_events_and_clean_stop():
    feed = LiveFeed("run", "replay")
    server = LiveServer(feed, "127.0.0.1", 0)
    url = server.start()
    port = server.port
    try:
        assert url == f"http://127.0.0.1:{port}/"
        page = urllib.request.urlopen(url, timeout=5).read().decode()
        assert "/static/plotly.min.js" in page and 'id="slip-alarm"' in page and "http" not in page.split(
            "<body>")[0].replace('http-equiv', '')  # no external asset
        assert len(urllib.request.urlopen(url + "static/plotly.min.js", timeout=5).read()) > 1_000_000
        assert b"EventSource" in urllib.request.urlopen(url + "static/live.js", timeout=5).read()
        assert urllib.request.urlopen(url + "static/live.css", timeout=5).status == 200
        # the event stream: the snapshot, then what is published
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
        conn.request("GET", "/events")
        resp = conn.getresponse()
        assert resp.getheader("Content-Type") == "text/event-stream"

        def next_event():
            while True:
                line = resp.readline()
                if line.startswith(b"data: "):
                    return json.loads(line[6:])

        assert next_event()["type"] == "snapshot"
        feed.publish(_live(30.0, 30, 0.0, [0, 0, 0]))
        assert next_event()["type"] == "point"
        assert next_event()["type"] == "status"
        # stop with the stream still open: it ends, the socket closes
        t0 = time.monotonic()
        server.stop()
        assert time.monotonic() - t0 < 5
        assert resp.read().strip() == b""  # the server ended the stream
        conn.close()
    finally:
        server.stop()
    assert not any(t.name == "graphmap-live-server" for t in threading.enumerate())
    assert _can_bind(port)


def test_port_in_use_is_a_clear_error(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        from graphmap.cli import main

        code = main(["online", str(RUN), "--out", str(tmp_path / "o"), "--serve", f"127.0.0.1:{port}", "-q"])
    assert code == 2


def test_sigint_stops_the_served_replay_leaving_no_port_or_child(tmp_path):
    port = _free_port()
    url = f"http://127.0.0.1:{port}/"
    # a --realtime replay at 40x (160 s in 4 s), so that the figure worker processes (they draw the
    # outputs' figures after the estimate) are soon running when Ctrl-C comes
    proc = subprocess.Popen([sys.executable, "-m", "graphmap.cli", "online", str(RUN), "--out", str(tmp_path / "o"),
                             "--realtime", "--speed", "40", "--serve", f"127.0.0.1:{port}", "--figure-workers", "2",
                             "-q"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    try:
        _wait_state(url, proc)
        t_up = time.monotonic()
        # a browser's event stream is open while Ctrl-C comes
        conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        conn.request("GET", "/events")
        resp = conn.getresponse()
        resp.readline()
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60 and not _children(proc.pid):
            time.sleep(0.05)
        kids = _children(proc.pid)
        assert kids, "the figure worker processes should be running"
        assert time.monotonic() - t_up > 0.9 * 130 / 40  # paced: the pull (30-160 s) took 130 s / 40
        time.sleep(0.3)
        proc.send_signal(signal.SIGINT)
        code = proc.wait(timeout=30)
        err = proc.stderr.read()
        conn.close()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code == 130, err
    assert "stopped by SIGINT" in err
    assert not [k for k in kids if _alive(k)], "a child process survived"
    assert _can_bind(port)
    assert not (tmp_path / "o").exists()


def test_ctrl_c_ends_a_followed_pass_and_writes_the_outputs(tmp_path):
    """--follow --serve: the logger stops without its end marker; Ctrl-C ends the pass, the
    outputs are written (exit 0, or 3 for the verdict FAIL of a pass cut short), the page had the
    final verdict, the port is free."""
    run_dir = tmp_path / "live"
    subprocess.run([sys.executable, "-m", "graphmap.live.logger", str(RUN), str(run_dir), "--speed", "400",
                    "--stop-at", "158"], check=True, timeout=60)
    port = _free_port()
    url = f"http://127.0.0.1:{port}/"
    proc = subprocess.Popen([sys.executable, "-m", "graphmap.cli", "online", str(run_dir), "--follow", "--out",
                             str(tmp_path / "o"), "--serve", f"127.0.0.1:{port}", "--linger", "30",
                             "--figure-workers", "0", "-q"], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                            text=True)
    try:
        _wait_state(url, proc)
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60:  # wait until everything written is estimated
            pts = _wait_state(url, proc)["points"]
            if pts and pts[-1]["t_s"] >= 157.0:  # the last keyframe before the logger stopped at 158 s
                break
            time.sleep(0.2)
        proc.send_signal(signal.SIGINT)  # the pass ends here
        t0 = time.monotonic()
        state = {}
        while time.monotonic() - t0 < 60 and not state.get("final"):
            state = _wait_state(url, proc)
            time.sleep(0.2)
        verdict = state["final"]["verdict"]
        assert verdict in ("PASS", "WARN", "FAIL") and state["final"]["ended_by"] == "stopped"
        proc.send_signal(signal.SIGINT)  # ends the --linger
        code = proc.wait(timeout=30)
        err = proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert code == (3 if verdict == "FAIL" else 0), err
    assert (tmp_path / "o" / "centreline.csv").exists() and (tmp_path / "o" / "online.csv").exists()
    assert _can_bind(port)
