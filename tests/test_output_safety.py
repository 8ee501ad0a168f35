"""No command deletes a file it did not create (graphmap.outdir's rule for --out), and
a stop signal during the estimate or while the outputs are written leaves no
temporary directory and no process behind.

The estimate and the figures are replaced by fast stand-ins (the rule is the point,
not the estimate): ``graphmap.pipeline.estimate`` returns the truth of a synthetic run
(tests/test_evaluate.make_run) and ``method_png`` returns a few bytes."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from graphmap import outdir, pipeline
from graphmap.cli import main
from graphmap.io import write_run
from test_evaluate import make_estimate, make_run

TESTS = Path(__file__).resolve().parent
ROOT = TESTS.parent
SIM_CONFIG = ROOT / "configs" / "thesis_w_pipe.yaml"
SPEC = ROOT / "configs" / "import_whitespace_200hz.yaml"


def _fake_estimate(run, method="fg-batch", config=None):
    return make_estimate(make_run(), method=method)  # any estimate will do


@pytest.fixture
def fast(monkeypatch):
    """Estimates and figures in milliseconds."""
    import graphmap.figure_workers as fw

    monkeypatch.setattr(pipeline, "estimate", _fake_estimate)
    monkeypatch.setattr(fw, "method_png", lambda stem, *args: b"\x89PNG " + stem.encode())


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory) -> Path:
    """A run directory that passes load_run's plausibility checks: simulated once."""
    from dataclasses import replace

    from graphmap.sim import load_sim_config, simulate

    run = simulate(replace(load_sim_config(SIM_CONFIG), return_pass=False), seed=1).forward
    return write_run(replace(run, truth_trajectory=None), tmp_path_factory.mktemp("clean") / "R")


@pytest.fixture
def run_dir(clean_run, tmp_path) -> Path:
    return Path(shutil.copytree(clean_run, tmp_path / "R"))


def snapshot(d: Path) -> dict[str, bytes]:
    """Every file below d (relative path -> bytes), and every directory (-> None)."""
    out = {}
    for root, dirs, files in os.walk(d):
        for x in dirs:
            out[os.path.relpath(os.path.join(root, x), d)] = None
        for f in files:
            p = os.path.join(root, f)
            out[os.path.relpath(p, d)] = Path(p).read_bytes()
    return out


def leftovers(d: Path) -> list[str]:
    """Temporary directories of graphmap's atomic writes in d."""
    return [p.name for p in d.iterdir() if ".tmp-" in p.name or ".old-" in p.name or "graphmap-probe" in p.name]


def refused(capsys, code, *words) -> str:
    """The command was refused: exit 2, one line on stderr (progress lines on stdout or
    from earlier commands of the test are dropped by ``capsys.readouterr()`` first)."""
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("graphmap: error: "), err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]
    return lines[0]


def user_dir(tmp_path: Path) -> Path:
    d = tmp_path / "mine"
    (d / "sub").mkdir(parents=True)
    (d / "notes.docx").write_bytes(b"PK\x03\x04 the user's notes")
    (d / "sub" / "photo.jpg").write_bytes(b"\xff\xd8 a photo")
    return d


# --- every --out shape of the issue, for `graphmap run` ------------------------------------
@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_run_refuses_its_own_run_directory(fast, run_dir, capsys, overwrite):
    (run_dir / "notes.txt").write_text("the user's notes")
    before = snapshot(run_dir)
    code = main(["-q", "run", str(run_dir), "--out", str(run_dir), *overwrite])
    refused(capsys, code, "input")
    assert snapshot(run_dir) == before and leftovers(run_dir.parent) == []


@pytest.mark.parametrize("overwrite", [[], ["--overwrite"]])
def test_run_refuses_a_users_directory(fast, run_dir, tmp_path, capsys, overwrite):
    mine = user_dir(tmp_path)
    before = snapshot(mine)
    code = main(["-q", "run", str(run_dir), "--out", str(mine), *overwrite])
    refused(capsys, code, "did not write", "not even with --overwrite")
    assert snapshot(mine) == before and leftovers(tmp_path) == []


def test_run_refuses_the_parent_of_its_run_directory(fast, run_dir, tmp_path, capsys):
    before = snapshot(tmp_path)
    code = main(["-q", "run", str(run_dir), "--out", str(tmp_path), "--overwrite"])
    refused(capsys, code, "input")
    assert snapshot(tmp_path) == before


def test_run_refuses_the_same_input_spelt_differently(fast, run_dir, tmp_path, capsys):
    (tmp_path / "link").symlink_to(run_dir)
    code = main(["-q", "run", str(run_dir), "--out", str(tmp_path / "link" / ".." / "R"), "--overwrite"])
    refused(capsys, code)
    assert snapshot(run_dir) == snapshot(tmp_path / "link")


def test_run_refuses_the_current_directory(fast, run_dir, tmp_path, capsys, monkeypatch):
    here = user_dir(tmp_path)
    monkeypatch.chdir(here)
    before = snapshot(here)
    for out in (".", "sub/..", str(here)):
        refused(capsys, main(["-q", "run", str(run_dir), "--out", out, "--overwrite"]), "current directory")
    # a directory holding the current one
    refused(capsys, main(["-q", "run", str(run_dir), "--out", "..", "--overwrite"]))
    assert snapshot(here) == before and leftovers(tmp_path) == []


def test_run_refuses_an_empty_out(fast, run_dir, capsys):
    refused(capsys, main(["-q", "run", str(run_dir), "--out", ""]), "--out is empty")


def test_run_refuses_the_root(fast, run_dir, capsys):
    before = sorted(os.listdir("/"))
    refused(capsys, main(["-q", "run", str(run_dir), "--out", "/", "--overwrite"]), "root")
    assert sorted(os.listdir("/")) == before  # no ..old-XXXX at the root


def test_run_refuses_home(fast, run_dir, tmp_path, capsys, monkeypatch):
    home = user_dir(tmp_path)
    monkeypatch.setenv("HOME", str(home))
    before = snapshot(home)
    refused(capsys, main(["-q", "run", str(run_dir), "--out", str(home), "--overwrite"]), "home")
    refused(capsys, main(["-q", "run", str(run_dir), "--out", "~", "--overwrite"]))  # not expanded by a shell
    assert snapshot(home) == before


def test_run_refuses_a_read_only_location_before_the_estimate(run_dir, tmp_path, capsys, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    (ro / "kept.txt").write_text("kept")
    ro.chmod(0o555)
    real_mkdir = os.mkdir

    def mkdir(path, *a, **k):  # what a non-root user sees (root may write in a 0555 directory)
        if str(path).startswith(str(ro)):
            raise PermissionError(13, "Permission denied", str(path))
        return real_mkdir(path, *a, **k)

    monkeypatch.setattr(os, "mkdir", mkdir)
    monkeypatch.setattr(pipeline, "estimate", lambda *a, **k: pytest.fail("estimated before refusing"))
    try:
        refused(capsys, main(["-q", "run", str(run_dir), "--out", str(ro / "out")]), "cannot write", "Permission")
    finally:
        ro.chmod(0o755)
    assert snapshot(ro) == {"kept.txt": b"kept"}


def test_a_write_that_fails_late_is_one_line_and_exit_1(fast, run_dir, tmp_path, capsys, monkeypatch):
    import graphmap.io

    def full(*a, **k):
        raise OSError(28, "No space left on device", str(tmp_path / "out"))

    monkeypatch.setattr(graphmap.io.tempfile, "mkdtemp", full)
    code = main(["-q", "run", str(run_dir), "--out", str(tmp_path / "out"), "--figure-workers", "0"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1 and "No space left on device" in err[0], err
    assert not (tmp_path / "out").exists()


# --- the other commands ----------------------------------------------------------------------
def _commands(run_dir: Path, out: Path) -> dict[str, list[str]]:
    log = run_dir.parent / "probe.txt"
    log.write_text("0 0 0 0 0 0 0\n")
    return {
        "online": ["online", str(run_dir), "--out", str(out)],
        "compare": ["compare", str(run_dir), "--out", str(out)],
        "demo": ["demo", "--out", str(out)],
        "simulate": ["simulate", str(SIM_CONFIG), "--out", str(out)],
        "import log": ["import", "log", str(log), "--spec", str(SPEC), "--out", str(out)],
    }


@pytest.mark.parametrize("command", ["online", "compare", "demo", "simulate", "import log"])
def test_every_command_refuses_a_users_directory(run_dir, tmp_path, capsys, command):
    mine = user_dir(tmp_path)
    before = snapshot(mine)
    code = main(["-q", *_commands(run_dir, mine)[command], "--overwrite"])
    refused(capsys, code, "did not write")
    assert snapshot(mine) == before and leftovers(tmp_path) == []


@pytest.mark.parametrize("command", ["online", "compare"])
def test_every_command_refuses_its_run_directory(run_dir, tmp_path, capsys, command):
    before = snapshot(run_dir)
    refused(capsys, main(["-q", *_commands(run_dir, run_dir)[command], "--overwrite"]), "input")
    assert snapshot(run_dir) == before


def test_gnss_imports_refuse_an_empty_out(tmp_path, capsys):
    pos = tmp_path / "entry.pos"
    pos.write_text("% nothing\n")
    refused(capsys, main(["-q", "import", "rtklib-pos", str(pos), "--name", "entry", "--out", ""]), "empty")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["entry.pos"]


# --- re-running over graphmap's own output ------------------------------------------------
def test_run_replaces_its_own_earlier_output_without_overwrite(fast, run_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["-q", "run", str(run_dir), "--out", str(out), "--figure-workers", "0"]) == 0
    manifest = outdir.read_manifest(out)
    assert manifest["command"] == "run" and "centreline.csv" in manifest["files"]
    assert set(manifest["files"]) == set(outdir.files_below(out))
    assert main(["-q", "run", str(run_dir), "--out", str(out), "--figure-workers", "0"]) == 0
    capsys.readouterr()
    # a file the user added: never replaced, not even with --overwrite
    (out / "my-notes.txt").write_text("mine")
    before = snapshot(out)
    refused(capsys, main(["-q", "run", str(run_dir), "--out", str(out), "--overwrite"]), "my-notes.txt")
    assert snapshot(out) == before


def test_another_commands_output_or_an_empty_directory_needs_overwrite(fast, run_dir, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["-q", "run", str(run_dir), "--out", str(out), "--figure-workers", "0"]) == 0
    capsys.readouterr()
    refused(capsys, main(["-q", "compare", str(run_dir), "--out", str(out)]), "graphmap run", "--overwrite")
    empty = tmp_path / "empty"
    empty.mkdir()
    refused(capsys, main(["-q", "run", str(run_dir), "--out", str(empty)]), "--overwrite")
    assert main(["-q", "run", str(run_dir), "--out", str(empty), "--overwrite", "--figure-workers", "0"]) == 0
    assert outdir.read_manifest(empty)["command"] == "run"


def test_simulate_needs_overwrite_even_over_its_own_run_directory(tmp_path, capsys, monkeypatch):
    from types import SimpleNamespace

    monkeypatch.setattr(pipeline, "simulate", lambda cfg, seed, ideal: SimpleNamespace(
        forward=make_run(), backward=make_run()))
    out = tmp_path / "sim"
    assert main(["-q", "simulate", str(SIM_CONFIG), "--out", str(out)]) == 0
    assert outdir.read_manifest(out)["command"] == "simulate"
    assert outdir.read_manifest(tmp_path / "sim-return")["command"] == "simulate"
    capsys.readouterr()
    refused(capsys, main(["-q", "simulate", str(SIM_CONFIG), "--out", str(out)]), "already exists", "--overwrite")
    assert main(["-q", "simulate", str(SIM_CONFIG), "--out", str(out), "--overwrite"]) == 0


def test_demo_runs_again_over_its_own_output(fast, clean_run, tmp_path, capsys, monkeypatch):
    from types import SimpleNamespace

    import graphmap.plots
    from graphmap.io import load_run

    run = load_run(clean_run)
    monkeypatch.setattr(pipeline, "simulate", lambda cfg, seed, ideal: SimpleNamespace(forward=run, backward=None))
    monkeypatch.setattr(pipeline, "METHODS", ("fg-batch",))
    monkeypatch.setattr(pipeline.compare, "__defaults__", (("fg-batch",), None, None, 0))
    monkeypatch.setattr(graphmap.plots, "comparison_figures", lambda tmp, run, estimates: None)
    out = tmp_path / "demo"
    assert main(["-q", "demo", "--out", str(out)]) == 0
    assert outdir.read_manifest(out)["command"] == "demo"
    assert (out / "run" / "imu.csv").exists() and (out / "results" / "fg-batch" / "centreline.csv").exists()
    assert main(["-q", "demo", "--out", str(out)]) == 0  # again, without --overwrite
    capsys.readouterr()
    (out / "results" / "mine.txt").write_text("mine")
    refused(capsys, main(["-q", "demo", "--out", str(out), "--overwrite"]), "mine.txt")
    assert (out / "results" / "mine.txt").read_text() == "mine"


def test_an_interrupted_demo_can_be_run_again(tmp_path):
    """What an interrupted demo leaves (its manifest, the run written, no results) is a
    demo's output: nothing in it that graphmap did not write."""
    out = tmp_path / "demo"
    out.mkdir()
    outdir.write_manifest(out, "demo", [])
    with outdir.output_directory(out / "run", "simulate") as tmp:
        write_run(make_run(), tmp)
    assert outdir.foreign_files(out) == []
    outdir.OutputGuard("demo").check(out)  # no exception


# --- stop signals ----------------------------------------------------------------------------
DRIVER = """
import os, sys, time
sys.path.insert(0, {tests!r})
from test_evaluate import make_estimate, make_run
import graphmap.outputs, graphmap.pipeline
phase, flag = sys.argv[1], sys.argv[2]

def ready_and_wait():
    open(flag, "w").close()
    time.sleep(60)

def estimate(run, method="fg-batch", config=None):
    if phase == "estimate":
        ready_and_wait()
    return make_estimate(make_run(), method=method)

graphmap.pipeline.estimate = estimate
if phase == "write":
    kml = graphmap.outputs.write_centreline_kml
    def slow_kml(path, *a, **k):  # inside the temporary directory
        ready_and_wait()
        return kml(path, *a, **k)
    graphmap.outputs.write_centreline_kml = slow_kml
from graphmap.cli import main
sys.exit(main(sys.argv[3:]))
"""


def _stat(pid: int) -> tuple[int, int, str] | None:
    """(ppid, pgid, state) of a process, None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text.rsplit(")", 1)[1].split()
    return int(fields[1]), int(fields[2]), fields[0]


def _processes() -> dict[int, tuple[int, int, str]]:
    out = {}
    for name in os.listdir("/proc"):
        if name.isdigit() and (s := _stat(int(name))) is not None:
            out[int(name)] = s
    return out


@pytest.mark.skipif(not Path("/proc/self/stat").exists(),
                    reason="finds the leftover processes through /proc (Linux); CI and the forking figure workers are Linux")
@pytest.mark.parametrize("phase", ["estimate", "write"])
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGINT])
def test_a_stop_signal_leaves_no_temporary_directory_and_no_process(run_dir, tmp_path, phase, signum):
    driver = tmp_path / "driver.py"
    driver.write_text(textwrap.dedent(DRIVER.format(tests=str(TESTS))))
    flag, out = tmp_path / "ready", tmp_path / "results" / "out"
    (tmp_path / "results").mkdir()
    proc = subprocess.Popen([sys.executable, str(driver), phase, str(flag), "-q", "run", str(run_dir),
                             "--out", str(out), "--figure-workers", "1"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not flag.exists():
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the driver never reached the phase"
            time.sleep(0.02)
        if phase == "write":
            assert [p for p in (tmp_path / "results").iterdir() if ".tmp-" in p.name]
        workers = [pid for pid, (ppid, _, _) in _processes().items() if ppid == proc.pid]
        assert workers, "the figure worker was not started"
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    err = err.decode()
    assert proc.returncode == 128 + signum, err
    assert err.strip().splitlines() == [f"graphmap: error: stopped by {signal.Signals(signum).name}; "
                                        "no output left half-written"], err
    assert list((tmp_path / "results").iterdir()) == []  # no .out.tmp-XXXX, no out
    groups = {proc.pid, *workers}  # the command's session and each worker's group (its twin's too)
    deadline = time.monotonic() + 5
    while (alive := [pid for pid, (_, pgid, state) in _processes().items() if pgid in groups and state != "Z"]):
        assert time.monotonic() < deadline, f"processes left: {alive}"
        time.sleep(0.05)
