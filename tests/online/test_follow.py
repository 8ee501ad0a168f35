"""graphmap online --follow: a run directory read as the logger writes it.

The end-to-end test runs a writer process (``graphmap.live.logger``: the reference
run's rows appended at 20x real time, in pieces that end inside a line, gnss.csv
appearing at 20 s with the entry fix and the exit fix arriving late, at 150 s, after
its keyframe at 145 s) while ``graphmap online --follow`` runs, and requires the final
estimate to equal the replay's (the committed fg-isam2 centreline, which
tests/test_sample_runs.py keeps current) to 1 mm. The follower is given the pipe's
bearing at the entry by compass (60 +- 5 deg), as the README advises for a live pass.
The latency target (p95 <= 0.5 s at 20x) is measured by scripts/benchmark_follow.py
(sample_runs/benchmarks/follow.md); here, with the test suite sharing two cores, only a
bound that catches a follower falling behind for good (see the test).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from graphmap.errors import InputError
from graphmap.online.follow import END_MARKER, FollowOptions, RunFollower
from graphmap.online.stream import GnssEvent, ImuEvent, OdometerEvent

ROOT = Path(__file__).resolve().parents[2]
RUN = ROOT / "sample_runs" / "thesis-w-pipe" / "run-a-to-b"
REPLAY_CENTRELINE = ROOT / "sample_runs" / "thesis-w-pipe" / "compare-a-to-b" / "fg-isam2" / "centreline.csv"
IMU_HEADER = "t,wx,wy,wz,fx,fy,fz\n"
ODO_HEADER = "t,count\n"


def _imu_row(t: float) -> str:
    return f"{t},0.0,0.0,0.0,0.0,0.0,-9.8\n"


def _start(tmp_path: Path) -> Path:
    d = tmp_path / "run"
    d.mkdir()
    shutil.copyfile(RUN / "run.yaml", d / "run.yaml")
    return d


def _no_sleep(_s: float) -> None:
    pass


def test_partial_last_line_is_waited_for(tmp_path):
    d = _start(tmp_path)
    (d / "imu.csv").write_text(IMU_HEADER + _imu_row(0.0) + "0.01,0.0,0.0")  # the second line is being written
    f = RunFollower(d)
    f.poll()
    assert f.imu_t == [0.0]
    with open(d / "imu.csv", "a") as fh:
        fh.write(",0.0,0.0,0.0,-9.8\n")
    f.poll()
    assert f.imu_t == [0.0, 0.01]


def test_header_written_in_pieces_and_late_files(tmp_path):
    d = _start(tmp_path)
    f = RunFollower(d)
    assert not f.poll()  # nothing there yet: waited for
    (d / "odometer.csv").write_text("t,co")
    assert not f.poll()
    with open(d / "odometer.csv", "a") as fh:
        fh.write("unt\n0.0,0\n0.01,1\n")
    assert f.poll() and f.odo_count == [0, 1]
    gnss = (RUN / "gnss.csv").read_text().splitlines(keepends=True)
    (d / "gnss.csv").write_text("".join(gnss[:2]))
    f.poll()
    assert f.fixes_received() == ("entry",)
    tmp = d / "gnss.csv.tmp"
    tmp.write_text("".join(gnss))  # replaced whole, as graphmap import nmea does
    tmp.replace(d / "gnss.csv")
    f.poll()
    assert f.fixes_received() == ("entry", "exit")


def test_bad_row_names_file_and_line(tmp_path):
    d = _start(tmp_path)
    (d / "imu.csv").write_text(IMU_HEADER + _imu_row(0.0) + "0.01,0.0,x,0.0,0.0,0.0,-9.8\n")
    with pytest.raises(InputError, match=r"imu.csv:3: column 'wy': non-numeric value 'x'"):
        RunFollower(d).poll()
    (d / "imu.csv").write_text(IMU_HEADER + _imu_row(0.0) + _imu_row(0.0))
    with pytest.raises(InputError, match=r"imu.csv:3: column 't' must be strictly increasing"):
        RunFollower(d).poll()


def test_truncated_file_is_an_error(tmp_path):
    d = _start(tmp_path)
    (d / "imu.csv").write_text(IMU_HEADER + _imu_row(0.0) + _imu_row(0.01))
    f = RunFollower(d)
    f.poll()
    (d / "imu.csv").write_text(IMU_HEADER)
    with pytest.raises(InputError, match="truncated or replaced"):
        f.poll()


def test_events_in_time_order_with_a_late_fix_and_the_end_marker(tmp_path):
    d = _start(tmp_path)
    imu = IMU_HEADER + "".join(_imu_row(k * 0.01) for k in range(5))
    odo = ODO_HEADER + "".join(f"{k * 0.02},{k}\n" for k in range(3))
    (d / "imu.csv").write_text(imu)
    (d / "odometer.csv").write_text(odo[:-2])  # the last odometer row unterminated
    gnss = (RUN / "gnss.csv").read_text().splitlines(keepends=True)
    (d / "gnss.csv").write_text("".join(gnss[:2]))
    f = RunFollower(d, FollowOptions(poll_s=0.001), sleep=_no_sleep)
    stream = f.events(((0.0, 0.015), (0.01, 0.02)))
    got = []
    for ev in stream:
        got.append(ev)
        if isinstance(ev, ImuEvent) and ev.t_s == 0.02:
            break
    kinds = [(type(e).__name__[0], e.t_s) for e in got]
    # entry (at the middle of the first window, 0.0075 s) between the IMU rows; at equal times IMU first
    assert kinds == [("I", 0.0), ("O", 0.0), ("G", 0.0075), ("I", 0.01), ("I", 0.02)]
    # the IMU at 0.03 waits for the odometer to reach 0.03 (its row 0.04 is unterminated)
    (d / "gnss.csv").write_text("".join(gnss))  # the exit fix, later than its occupation (0.015 s): at once
    with open(d / "odometer.csv", "a") as fh:
        fh.write("4")  # the logger's last line, without its newline: read as the last row at the end
    (d / END_MARKER).touch()
    rest = list(stream)
    kinds = [(type(e).__name__[0], e.t_s) for e in rest]
    assert kinds == [("O", 0.02), ("G", 0.02), ("I", 0.03), ("I", 0.04), ("O", 0.04)]
    assert isinstance(rest[1], GnssEvent) and rest[1].fix.name == "exit"
    assert f.odo_count[-1] == 4
    assert f.ended_by == "end marker"


def test_idle_timeout_ends_and_drops_an_unterminated_line(tmp_path):
    d = _start(tmp_path)
    (d / "imu.csv").write_text(IMU_HEADER + _imu_row(0.0) + _imu_row(0.01) + "0.02,0.0")
    (d / "odometer.csv").write_text(ODO_HEADER + "0.0,0\n0.01,0\n0.02,")
    now = [0.0]

    def sleep(s):
        now[0] += s

    f = RunFollower(d, FollowOptions(poll_s=0.5, idle_timeout_s=2.0), clock=lambda: now[0], sleep=sleep)
    evs = list(f.events(((0.0, 0.01),)))
    assert [e.t_s for e in evs if isinstance(e, ImuEvent)] == [0.0, 0.01]
    assert [e.t_s for e in evs if isinstance(e, OdometerEvent)] == [0.0, 0.01]
    assert f.ended_by == "idle timeout"


def _stamp_lines(stream, out: list) -> None:
    for line in stream:
        out.append((time.time(), line))


def _progress_t(line: str) -> float | None:
    parts = line.split()
    if len(parts) > 2 and parts[0] == "t" and parts[2] == "s":
        return float(parts[1])
    return None


def test_follow_a_run_written_at_20x_equals_the_replay(tmp_path):
    run_dir, log = tmp_path / "live", tmp_path / "writer.csv"
    config = tmp_path / "compass.yaml"  # the pipe's bearing at the entry pit by compass (truth 58.7 deg)
    config.write_text("online:\n  initial_heading_deg: 60.0\n  heading_sigma_deg: 5.0\n")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    follow = subprocess.Popen([sys.executable, "-m", "graphmap.cli", "online", str(run_dir), "--follow",
                               "--out", str(tmp_path / "out"), "--idle-timeout", "30", "--figure-workers", "0",
                               "--config", str(config)],
                              stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, env=env)
    lines: list = []
    reader = threading.Thread(target=_stamp_lines, args=(follow.stderr, lines), daemon=True)
    reader.start()
    writer = subprocess.run([sys.executable, "-m", "graphmap.live.logger", str(RUN), str(run_dir), "--speed", "20",
                             "--entry-at", "20", "--exit-at", "150", "--log", str(log)], timeout=120)
    assert writer.returncode == 0
    follow.wait(timeout=120)
    reader.join(timeout=5)
    text = "".join(line for _, line in lines)
    assert follow.returncode == 0, text
    assert "followed" in text and "(end marker)" in text and "quality: PASS" in text
    # the final estimate equals the replay's
    got = pd.read_csv(tmp_path / "out" / "centreline.csv")
    ref = pd.read_csv(REPLAY_CENTRELINE)
    assert len(got) == len(ref)
    d = np.abs(got[["e", "n", "u"]].to_numpy() - ref[["e", "n", "u"]].to_numpy()).max()
    assert d <= 1e-3, f"followed estimate is {d * 1e3:.2f} mm from the replay's"
    assert (tmp_path / "out" / "online.csv").exists()
    # latency: from the writer's flush of a keyframe's row to the progress line of its estimate
    w = pd.read_csv(log)
    lat = []
    for wall, line in lines:
        t = _progress_t(line)
        if t is not None:
            i = int(np.searchsorted(w.t.to_numpy(), t - 1e-9))
            if i < len(w):
                lat.append(wall - w.wall.to_numpy()[i])
    lat = np.array(lat)
    assert len(lat) >= 120
    p95 = float(np.percentile(lat, 95))
    print(f"follow latency at 20x: p50 {np.median(lat):.3f} s, p95 {p95:.3f} s, max {lat.max():.3f} s, "
          f"load average {os.getloadavg()[0]:.1f}")
    # The latency target (p95 0.5 s at 20x) is a benchmark's (scripts/benchmark_follow.py,
    # sample_runs/benchmarks/follow.md), not this test's: on a shared machine p95 was 1.2-3.2 s at
    # load 1.5-4.7. Asserted here: the follower keeps up with the writer (one that falls behind for
    # good ends tens of seconds late; the pass itself lasts 8 s at 20x).
    assert p95 <= 10.0, f"p95 latency {p95:.2f} s at 20x: the follower fell behind the writer"
