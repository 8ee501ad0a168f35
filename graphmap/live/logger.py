"""A stand-in for the probe's logger: a finished run directory written into another one
as the logger writes it during the pull (demos of ``graphmap online --follow``, its tests
and ``scripts/benchmark_follow.py``).

``write_as_logger(src, dst, speed)`` copies ``run.yaml`` first, then appends the rows of
``imu.csv`` and ``odometer.csv`` in time order at ``speed`` times real time, in chunks of
``chunk_s`` of wall time; each chunk is written in two pieces, the first ending inside a
line (``split_lines``), so that a follower sees partial last lines. ``gnss.csv`` appears
with its ``entry`` row when the data time reaches ``entry_at_s`` and gets its ``exit``
row at ``exit_at_s`` (the exit fix arrives when the probe stands at the exit). The other
files of the run directory (markers, truth) are copied at the end, then the end marker
``END`` is created. ``log`` (optional) gets one line per chunk: the data time of its
last row and the wall time (``time.time``) just after it was flushed: the follower's
latency is measured from it.

Run as a script: ``python -m graphmap.live.logger SRC DST [--speed X]``.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

from graphmap.io import GNSS_CSV, IMU_CSV, ODOMETER_CSV, RUN_YAML
from graphmap.online.follow import END_MARKER

__all__ = ["write_as_logger"]


def _rows(path: Path) -> tuple[bytes, list[tuple[float, bytes]]]:
    lines = path.read_bytes().splitlines(keepends=True)
    rows = []
    for raw in lines[1:]:
        if not raw.endswith(b"\n"):
            raw += b"\n"
        rows.append((float(raw.split(b",", 1)[0]), raw))
    return lines[0], rows


def write_as_logger(src: str | Path, dst: str | Path, speed: float = 20.0, chunk_s: float = 0.02,
                    entry_at_s: float | None = None, exit_at_s: float | None = None, split_lines: bool = True,
                    end_marker: bool = True, log: str | Path | None = None, stop_at_s: float | None = None) -> None:
    """Write ``src`` into the new directory ``dst`` as a logger would (module docstring).
    ``entry_at_s``/``exit_at_s``: data times at which gnss.csv gets its entry/exit row
    (default: the entry at the start, the exit at the end); ``stop_at_s``: stop writing
    at that data time, leaving a partial line and no end marker (a logger cut off)."""
    src, dst = Path(src), Path(dst)
    dst.mkdir(parents=True, exist_ok=False)
    shutil.copyfile(src / RUN_YAML, dst / RUN_YAML)
    gnss_lines = (src / GNSS_CSV).read_bytes().splitlines(keepends=True)
    gnss_header = gnss_lines[0]
    gnss_rows = {ln.split(b",", 1)[0].strip().decode(): ln for ln in gnss_lines[1:]}
    streams = []
    for name in (IMU_CSV, ODOMETER_CSV):
        header, rows = _rows(src / name)
        fh = open(dst / name, "wb", buffering=0)
        fh.write(header)
        streams.append([fh, rows, 0])
    t0 = min(rows[0][0] for _, rows, _ in streams)
    t_end = max(rows[-1][0] for _, rows, _ in streams)
    plan = [(entry_at_s if entry_at_s is not None else t0, "entry"),
            (exit_at_s if exit_at_s is not None else t_end, "exit")]
    plan += [(t_end, n) for n in gnss_rows if n not in ("entry", "exit")]
    plan.sort(key=lambda x: x[0])
    gnss_written: list[bytes] = []
    log_fh = open(log, "w", buffering=1) if log is not None else None
    if log_fh is not None:
        log_fh.write("t,wall\n")
    start = time.time()
    try:
        while True:
            t_data = t0 + (time.time() - start) * speed
            if stop_at_s is not None and t_data >= stop_at_s:
                for fh, rows, i in streams:
                    while i < len(rows) and rows[i][0] <= stop_at_s:
                        fh.write(rows[i][1])
                        i += 1
                    if i < len(rows):
                        fh.write(rows[i][1][:len(rows[i][1]) // 2])  # cut off in the middle of a line
                break
            newest = None
            for s in streams:
                fh, rows, i = s
                j = i
                while j < len(rows) and rows[j][0] <= t_data:
                    j += 1
                if j > i:
                    data = b"".join(r for _, r in rows[i:j])
                    if split_lines and len(data) > 2:
                        cut = len(data) - len(rows[j - 1][1]) // 2
                        fh.write(data[:cut])
                        time.sleep(min(chunk_s / 4, 0.005))
                        fh.write(data[cut:])
                    else:
                        fh.write(data)
                    s[2] = j
                    newest = rows[j - 1][0] if newest is None else max(newest, rows[j - 1][0])
            while plan and plan[0][0] <= t_data:
                _, name = plan.pop(0)
                if name in gnss_rows:
                    gnss_written.append(gnss_rows[name])
                    tmp = dst / (GNSS_CSV + ".tmp")
                    tmp.write_bytes(gnss_header + b"".join(gnss_written))
                    tmp.replace(dst / GNSS_CSV)  # as graphmap import rtklib-pos/nmea rewrite it
            if newest is not None and log_fh is not None:
                log_fh.write(f"{newest!r},{time.time()!r}\n")
            if all(i >= len(rows) for _, rows, i in streams) and not plan:
                break
            time.sleep(chunk_s)
    finally:
        for fh, _, _ in streams:
            fh.close()
        if log_fh is not None:
            log_fh.close()
    if stop_at_s is not None:
        return
    for p in src.iterdir():
        if p.is_file() and not (dst / p.name).exists() and p.name != END_MARKER:
            shutil.copyfile(p, dst / p.name)
    if end_marker:
        (dst / END_MARKER).touch()


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m graphmap.live.logger", description=__doc__.split("\n\n")[0])
    ap.add_argument("src", help="a finished run directory")
    ap.add_argument("dst", help="the directory to write (must not exist)")
    ap.add_argument("--speed", type=float, default=20.0, help="times real time (default 20)")
    ap.add_argument("--entry-at", type=float, default=None, metavar="T", help="data time of the entry fix's row")
    ap.add_argument("--exit-at", type=float, default=None, metavar="T", help="data time of the exit fix's row")
    ap.add_argument("--log", default=None, help="CSV of (data time, wall time) per written chunk")
    ap.add_argument("--stop-at", type=float, default=None, metavar="T",
                    help="stop at this data time in the middle of a line, without the end marker")
    a = ap.parse_args(argv)
    write_as_logger(a.src, a.dst, a.speed, entry_at_s=a.entry_at, exit_at_s=a.exit_at, log=a.log,
                    stop_at_s=a.stop_at)


if __name__ == "__main__":
    main()
