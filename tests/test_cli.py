"""Command-line smoke runs: simulate, run, bad input, demo."""

import json
from pathlib import Path

import pytest

from graphmap.cli import main

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "configs" / "thesis_w_pipe.yaml"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("cli") / "run"
    assert main(["-q", "simulate", str(CONFIG), "--out", str(out), "--seed", "4"]) == 0
    return out


def test_simulate_writes_both_passes(run_dir):
    for d in (run_dir, run_dir.with_name("run-return")):
        assert {"run.yaml", "imu.csv", "odometer.csv", "gnss.csv", "truth_trajectory.csv"} <= {
            p.name for p in d.iterdir()}


def test_simulate_refuses_to_overwrite(run_dir, capsys):
    assert main(["-q", "simulate", str(CONFIG), "--out", str(run_dir)]) == 2
    assert "already exists" in capsys.readouterr().err


def test_run_fg_batch_writes_deliverables(run_dir, tmp_path):
    out = tmp_path / "out"
    assert main(["-q", "run", str(run_dir), "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"centreline.csv", "centreline.geojson", "centreline.kml", "metrics.json", "report.html"} <= names
    m = json.loads((out / "metrics.json").read_text())
    assert m["method"] == "fg-batch"
    assert m["trajectory"]["max_horizontal_m"] < 0.3  # a sane estimate, not a benchmark


def test_bad_run_yaml_exits_2_with_file_and_line(run_dir, tmp_path, capsys):
    bad = tmp_path / "bad"
    bad.mkdir()
    for p in run_dir.iterdir():
        (bad / p.name).write_bytes(p.read_bytes())
    text = (bad / "run.yaml").read_text().replace("odometer:\n", "odometer:\n  wheel_radius_m: 0.1\n", 1)
    (bad / "run.yaml").write_text(text)
    line = text.splitlines().index("  wheel_radius_m: 0.1") + 1
    out = tmp_path / "out"
    assert main(["-q", "run", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"run.yaml:{line}:" in err and "wheel_radius_m" in err
    assert not out.exists()  # nothing written half-way


def test_online_replay_logs_every_update(run_dir, tmp_path, capsys):
    out = tmp_path / "online"
    assert main(["-q", "online", str(run_dir), "--out", str(out)]) == 0
    lines = (out / "online.csv").read_text().splitlines()
    header = lines[0].split(",")
    assert header[:3] == ["t", "keyframe", "chainage"] and "update_ms" in header
    rows = [dict(zip(header, line.split(","))) for line in lines[1:]]
    assert len(rows) > 100  # one per keyframe of the 160 s run
    assert rows[0]["gnss"] == "entry" and rows[-1]["gnss"] == "entry+exit"  # the exit fix arrives at the end
    assert (out / "centreline.csv").exists() and (out / "report.html").exists()


def test_run_two_passes_in_one_graph(run_dir, tmp_path):
    out = tmp_path / "two"
    assert main(["-q", "run", str(run_dir), str(run_dir.with_name("run-return")), "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert m["method"] == "fg-batch-two-way"
    assert m["trajectory"]["max_horizontal_m"] < 0.3


def test_two_passes_need_fg_batch(run_dir, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["run", str(run_dir), str(run_dir), "--method", "ekf-lc", "--out", str(tmp_path / "x")])
    assert exc.value.code == 2 and "fg-batch only" in capsys.readouterr().err
