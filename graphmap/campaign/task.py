"""One campaign task, run on a Dask worker: a pass (or a pair) through
``graphmap.pipeline.run_method``, the library function of ``graphmap run``.

The task travels as paths (:class:`PassTask`) and comes back as scalars
(:class:`PassResult`): no GTSAM object, array or run is pickled. The worker reads the
run directories and writes ``OUT/passes/<name>/`` itself, atomically (built in
``.NAME.tmp-XXXX`` beside it, renamed into place whole), with a stamp,
``.graphmap-stamp.json``, listed in the directory's manifest:

- ``stamp``: SHA-256 over the graphmap version, the method, the resolved estimator
  configuration (every option in force) and every input file's path and SHA-256;
- ``summary``: the pass's row of campaign.csv.

A task whose stamp matches the existing directory's (and whose manifest lists exactly
the files there) is not recomputed: it returns the stamped summary (status
``reused``). Any exception of the pass (bad input, a solver error) is returned as
status ``failed`` with its one-line message; it never stops the campaign.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

STAMP = ".graphmap-stamp.json"
STAMP_FORMAT = "graphmap-stamp/1"
DONE, REUSED, FAILED = "done", "reused", "failed"
_HASH_CHUNK = 1 << 20


@dataclass(frozen=True)
class PassTask:
    name: str
    run_dirs: tuple[str, ...]  # absolute paths every worker can read
    out_dir: str  # OUT/passes/<name>, absolute
    method: str
    config_path: str | None  # the pass's estimator config (absolute), None: defaults


@dataclass(frozen=True)
class PassResult:
    """A pass's row of campaign.csv (scalars only; see ``graphmap.campaign.summary``)."""

    name: str
    run_dirs: tuple[str, ...]
    method: str
    status: str  # done, reused, failed
    out_dir: str
    error: str = ""  # the one-line message of a failed pass
    verdict: str | None = None  # PASS / WARN / FAIL (None: not assessed or failed)
    reasons: tuple[str, ...] = ()
    length_m: float | None = None
    runtime_s: float | None = None  # the estimate's own wall time
    task_s: float | None = None  # the whole task on the worker (load, estimate, outputs)
    scale_error: float | None = None  # odometer k estimated
    scale_error_sigma: float | None = None
    calibration_stale: bool | None = None  # k beyond 3 sigma of run.yaml's
    max_sigma_m: float | None = None  # largest 1-sigma of any axis along the centreline
    slips: int | None = None  # detected slips (spans of rejected odometer increments)
    slip_s: float | None = None  # their total duration
    stamp: str = ""
    warnings: tuple[str, ...] = field(default=())  # graphmap's log warnings during the task


def _version() -> str:
    from graphmap.outdir import _version as v

    return v()


def _file_hashes(run_dir: Path) -> list[tuple[str, str]]:
    from graphmap.outdir import MANIFEST

    out = []
    for root, dirs, files in os.walk(run_dir):
        dirs.sort()
        for f in sorted(files):
            p = Path(root) / f
            rel = p.relative_to(run_dir).as_posix()
            if rel == MANIFEST:  # a re-simulated run with the same data keeps its stamp
                continue
            h = hashlib.sha256()
            with open(p, "rb") as fh:
                while chunk := fh.read(_HASH_CHUNK):
                    h.update(chunk)
            out.append((rel, h.hexdigest()))
    return out


def compute_stamp(task: PassTask) -> tuple[str, dict]:
    """(stamp, what it covers) of a task. Raises like ``load_run`` for a missing run directory."""
    from graphmap.errors import InputError
    from graphmap.pipeline import load_estimator_config

    inputs = []
    for d in task.run_dirs:
        if not Path(d).is_dir():
            raise InputError(d, None, "run directory does not exist" if not Path(d).exists() else "not a directory")
        inputs.append({"run_dir": d, "files": _file_hashes(Path(d))})
    resolved = load_estimator_config(task.config_path).resolved()
    resolved.pop("source", None)
    covered = {"graphmap_version": _version(), "method": task.method, "estimators": resolved, "inputs": inputs}
    text = json.dumps(covered, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest(), covered


def read_stamp(out_dir: str | Path) -> dict | None:
    try:
        doc = json.loads((Path(out_dir) / STAMP).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) and doc.get("format") == STAMP_FORMAT else None


def _complete(out_dir: Path) -> bool:
    """The directory holds exactly what its manifest lists (nothing lost, nothing added)."""
    from graphmap.outdir import files_below, read_manifest

    m = read_manifest(out_dir)
    return m is not None and sorted(m["files"]) == files_below(out_dir)


class _Capture(logging.Handler):
    """graphmap's warnings during a task, returned with the result (the client shows them)
    instead of going to the worker's stderr."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.messages.append(record.getMessage())
        except Exception:  # a broken log call must not fail the pass
            pass


def _summary(est, out_dir: Path) -> dict:
    """The campaign.csv values of a finished estimate (and its written centreline.csv)."""
    import numpy as np
    import pandas as pd

    from graphmap.calibration import stated_calibration_check
    from graphmap.evaluate import slip_intervals
    from graphmap.outputs import CENTRELINE_CSV

    cl = pd.read_csv(out_dir / CENTRELINE_CSV)
    sig = [c for c in ("sigma_e", "sigma_n", "sigma_u") if c in cl.columns]
    max_sigma = float(np.nanmax(cl[sig].to_numpy())) if sig and len(cl) else None
    slips = slip_intervals(est) if est.robust_weights is not None else None
    cal = est.calibration
    chk = stated_calibration_check(cal)
    q = est.quality
    return {"verdict": None if q is None else q.verdict, "reasons": [] if q is None else list(q.reasons),
            "length_m": float(cl["chainage"].iloc[-1]) if len(cl) else 0.0, "runtime_s": float(est.runtime_s),
            "scale_error": None if cal is None else float(cal.scale_error),
            "scale_error_sigma": None if cal is None or cal.scale_error_sigma is None else float(cal.scale_error_sigma),
            "calibration_stale": None if chk is None else bool(chk.stale),
            "max_sigma_m": max_sigma,
            "slips": None if slips is None else len(slips),
            "slip_s": None if slips is None else float(sum(b - a for a, b in slips))}


def _result(task: PassTask, status: str, summary: dict, stamp: str, t0: float, warnings) -> PassResult:
    keep = {k: summary.get(k) for k in ("verdict", "length_m", "runtime_s", "scale_error", "scale_error_sigma",
                                        "calibration_stale", "max_sigma_m", "slips", "slip_s")}
    return PassResult(task.name, task.run_dirs, task.method, status, task.out_dir,
                      reasons=tuple(summary.get("reasons") or ()), task_s=time.perf_counter() - t0,
                      stamp=stamp, warnings=tuple(warnings), **keep)


def _message(exc: BaseException) -> str:
    from graphmap.errors import InputError

    text = str(exc) if isinstance(exc, InputError) else f"{type(exc).__name__}: {exc}"
    return " ".join(text.split())  # one line


def run_pass(task: PassTask) -> PassResult:
    """Run one task on this process (a Dask worker, or the caller); never raises for the
    pass's own errors (status ``failed``)."""
    from graphmap.io import atomic_directory
    from graphmap.outdir import OutputGuard, record_written
    from graphmap.pipeline import run_method

    t0 = time.perf_counter()
    glog = logging.getLogger("graphmap")
    capture = _Capture()
    glog.addHandler(capture)
    propagate, level = glog.propagate, glog.level
    glog.propagate = False  # off the worker's stderr; the client logs them
    if glog.level == logging.NOTSET or glog.level > logging.WARNING:
        glog.setLevel(logging.WARNING)
    stamp = ""
    try:
        stamp, covered = compute_stamp(task)
        out = Path(task.out_dir)
        old = read_stamp(out)
        if old is not None and old.get("stamp") == stamp and _complete(out):
            return _result(task, REUSED, old.get("summary") or {}, stamp, t0, capture.messages)
        # the existing pass directory is graphmap's own and holds none of the inputs (checked again
        # just before the rename, as `graphmap run` does)
        guard = OutputGuard("run", tuple(task.run_dirs) + ((task.config_path,) if task.config_path else ()),
                            overwrite=True)
        guard.check(out)
        with atomic_directory(out, before_replace=guard.check) as tmp:
            runs = list(task.run_dirs) if len(task.run_dirs) > 1 else task.run_dirs[0]
            est = run_method(runs, tmp, task.method, task.config_path, figure_workers=0)
            summary = _summary(est, tmp)
            doc = {"format": STAMP_FORMAT, "stamp": stamp, "graphmap_version": covered["graphmap_version"],
                   "method": task.method, "config": task.config_path, "inputs": covered["inputs"],
                   "summary": summary}
            (tmp / STAMP).write_text(json.dumps(doc, indent=1, allow_nan=True) + "\n", encoding="utf-8")
            (tmp / STAMP).chmod(0o644)
            record_written(tmp, STAMP)
        return _result(task, DONE, summary, stamp, t0, capture.messages)
    except Exception as exc:  # the pass failed; the campaign goes on
        return PassResult(task.name, task.run_dirs, task.method, FAILED, task.out_dir, error=_message(exc),
                          task_s=time.perf_counter() - t0, stamp=stamp, warnings=tuple(capture.messages))
    finally:
        glog.removeHandler(capture)
        glog.propagate = propagate
        glog.setLevel(level)


def result_to_dict(r: PassResult) -> dict:
    return asdict(r)
