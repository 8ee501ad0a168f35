"""graphmap batch on a real Dask LocalCluster (2 worker processes, nothing of Dask
mocked): failures recorded, a pair fused two-way, resume by stamp after the client is
interrupted, a worker killed mid-task. The passes are 6 m, 5 s still at each end,
simulated once for the module; a cluster is shared by the tests that can give
``--scheduler`` (the others start their own, as the command does by default)."""

from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from graphmap.campaign import DONE, FAILED, REUSED, load_campaign, run_campaign
from graphmap.campaign.spec import load_campaign_text
from graphmap.campaign.summary import CAMPAIGN_CSV, CAMPAIGN_GEOJSON, CAMPAIGN_GPKG, CAMPAIGN_HTML
from graphmap.campaign.task import STAMP, read_stamp
from graphmap.cli import main
from graphmap.errors import InputError
from graphmap.outdir import MANIFEST, OutputRefused, files_below, read_manifest
from graphmap.pipeline import simulate_to_dir

ROOT = Path(__file__).resolve().parents[1]
SIM_CONFIG = ROOT / "configs" / "thesis_w_pipe.yaml"
SEEDS = (1, 2, 3)


def short_config(tmp: Path) -> Path:
    """configs/thesis_w_pipe.yaml trimmed to a 6 m pipe with one joint, 5 s still, no slip."""
    text = SIM_CONFIG.read_text()
    text = re.sub(r"  pieces:.*?\n\n", "  pieces:\n    - {length_m: 3.0}\n"
                  "    - {length_m: 0.6, turn_deg: -30, climb_deg: 6}\n    - {length_m: 2.4}\n\n", text, flags=re.S)
    text = text.replace("still_start_s: 30", "still_start_s: 5").replace("still_end_s: 30", "still_end_s: 5")
    text = text.replace("slips_s: [[96, 102]]", "slips_s: []")
    assert "length_m: 5.7" not in text and "slips_s: []" in text
    p = tmp / "short.yaml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> Path:
    """runs/ with six run directories (three seeds, both directions: sN, sN-return)."""
    tmp = tmp_path_factory.mktemp("campaign")
    cfg = short_config(tmp)
    d = tmp / "runs"
    for s in SEEDS:
        simulate_to_dir(cfg, d / f"s{s}", seed=s)
    return d


def _campaign(runs: Path, tmp: Path, n_good: int, broken: bool) -> Path:
    """A campaign directory of n_good run directories (copies of the simulated ones) and,
    if asked, one whose imu.csv has a garbled line."""
    c = tmp / "campaign"
    c.mkdir()
    good = sorted(p for p in runs.iterdir() if p.is_dir())[:n_good]
    for p in good:
        shutil.copytree(p, c / p.name)
    if broken:
        b = shutil.copytree(good[0], c / "z-broken")
        lines = (b / "imu.csv").read_text().splitlines(keepends=True)
        lines[200] = "0.5,this,is,not,a,number,row\n"
        (b / "imu.csv").write_text("".join(lines))
    return c


@pytest.fixture(scope="module")
def cluster():
    """One LocalCluster of 2 worker processes for the tests that give --scheduler."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        yield c


def _csv(out: Path) -> dict[str, dict]:
    import csv

    with open(out / CAMPAIGN_CSV, newline="") as f:
        return {r["pass"]: r for r in csv.DictReader(f)}


def _assert_whole(out: Path, names) -> None:
    """Every pass directory complete (its manifest lists exactly what is there, the stamp
    among them), no temporary directory left, nothing in OUT its manifest does not cover."""
    from graphmap.outdir import foreign_files

    passes = out / "passes"
    assert not [p.name for p in passes.iterdir() if p.name.startswith(".")], "temporary directories left"
    for n in names:
        d = passes / n
        m = read_manifest(d)
        assert m is not None and m["command"] == "run"
        assert sorted(m["files"]) == files_below(d)
        assert STAMP in m["files"] and read_stamp(d)["stamp"]
        assert {"centreline.csv", "centreline.gpkg", "metrics.json", "report.html"} <= set(m["files"])
    assert foreign_files(out) == []
    assert read_manifest(out)["command"] == "batch"


def test_six_passes_one_broken(runs, tmp_path, capsys):
    """5 passes done, the broken one failed with its file:line message; exit 3; the
    summary has every pass, the GIS files every centreline."""
    camp = _campaign(runs, tmp_path, 5, broken=True)
    out = tmp_path / "out"
    code = main(["-q", "batch", str(camp), "--out", str(out), "--workers", "2"])
    err = capsys.readouterr().err
    assert code == 3
    assert "5 done, 0 reused, 1 failed" in err
    rows = _csv(out)
    assert len(rows) == 6
    good = [n for n in rows if n != "z-broken"]
    for n in good:
        r = rows[n]
        assert r["status"] == DONE and r["error"] == ""
        assert r["verdict"] in ("PASS", "WARN")
        assert 5.5 < float(r["length_m"]) < 6.5
        assert float(r["runtime_s"]) > 0 and 0 < float(r["max_sig_m"]) < 0.5
        assert abs(float(r["k"])) < 0.1 and float(r["k_sigma"]) > 0
        assert r["slips"] == "0" and r["method"] == "fg-batch"
    bad = rows["z-broken"]
    assert bad["status"] == FAILED and bad["verdict"] == ""
    assert re.search(r"z-broken/imu\.csv:\d+: ", bad["error"]), bad["error"]
    _assert_whole(out, good)
    assert not (out / "passes" / "z-broken").exists()

    import pyogrio

    for name in (CAMPAIGN_GEOJSON, CAMPAIGN_GPKG):
        info = pyogrio.read_info(out / name)
        assert info["features"] == 5 and info["geometry_type"] == "LineString Z"
        assert info["crs"] == "EPSG:4979" or "4326" in info["crs"]
        meta, _, geoms, fields = pyogrio.raw.read(out / name)
        cols = dict(zip(meta["fields"], fields))
        assert sorted(cols["pass"]) == sorted(good)
        assert set(cols["status"]) == {DONE}
    gj = json.loads((out / CAMPAIGN_GEOJSON).read_text())
    lon, lat, h = gj["features"][0]["geometry"]["coordinates"][0]
    assert 121 < lon < 122 and 29 < lat < 30 and 20 < h < 50  # RFC 7946 [lon, lat, h]

    page = (out / CAMPAIGN_HTML).read_text()
    assert "data:image/png;base64," in page
    table = page[page.index("<table>"):]
    assert table.index("z-broken") < min(table.index(n) for n in good)  # worst first
    assert all(f"passes/{n}/report.html" in page for n in good)


def test_pair_two_way_and_overrides(runs, tmp_path, cluster):
    """A campaign file: a pair fused two-way, a single pass with a per-pass override."""
    camp = tmp_path / "campaign.yaml"
    camp.write_text(f"""format: graphmap-campaign/1
root: {runs}
passes:
  - pair: [s1, s1-return]
    name: duct-1
  - run: s2
    config:
      fg:
        lm_max_iterations: 40
""")
    out = tmp_path / "out"
    res = run_campaign(camp, out, scheduler=cluster.scheduler_address, progress=False)
    assert res.all_passed and res.count(DONE) == 2
    rows = _csv(out)
    assert rows["duct-1"]["status"] == DONE
    assert rows["duct-1"]["runs"] == f"{runs / 's1'};{runs / 's1-return'}"
    resolved = (out / "passes" / "duct-1" / "resolved_config.yaml").read_text()
    assert "fg-batch" in resolved
    report = (out / "passes" / "duct-1" / "report.html").read_text()
    assert "two-way" in report  # the estimate's note: both passes in one graph
    assert read_stamp(out / "passes" / "duct-1")["inputs"][1]["run_dir"] == str(runs / "s1-return")
    cfg = out / "configs" / "s2.yaml"
    assert "lm_max_iterations: 40" in cfg.read_text()
    assert "lm_max_iterations: 40" in (out / "passes" / "s2" / "resolved_config.yaml").read_text()
    assert "configs/s2.yaml" in read_manifest(out)["files"]
    _assert_whole(out, ["duct-1", "s2"])


def _stamps(out: Path) -> dict[str, tuple[str, int, int]]:
    """pass -> (stamp, mtime_ns of the stamp and of centreline.csv) of every finished pass."""
    out_ = {}
    for d in (out / "passes").iterdir():
        if not d.name.startswith(".") and (d / STAMP).exists():
            out_[d.name] = (read_stamp(d)["stamp"], (d / STAMP).stat().st_mtime_ns,
                            (d / "centreline.csv").stat().st_mtime_ns)
    return out_


def test_resume_after_the_client_is_interrupted(runs, tmp_path, cluster):
    """SIGINT to `graphmap batch` once a pass has finished: exit 130, finished passes whole,
    no half-written one; the re-run recomputes only the rest (stamps and mtimes kept)."""
    camp = _campaign(runs, tmp_path, 6, broken=False)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "graphmap.cli", "-q", "batch", str(camp), "--out", str(out), "--workers", "2"]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if (out / "passes").is_dir() and _stamps(out):
            break
        time.sleep(0.1)
    assert proc.poll() is None, proc.stderr.read()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err
    assert "stopped by SIGINT" in err
    before = _stamps(out)
    assert 1 <= len(before) < 6
    finished = sorted(before)

    res = run_campaign(camp, out, scheduler=cluster.scheduler_address, progress=False)
    status = {r.name: r.status for r in res.results}
    assert {n for n, s in status.items() if s == REUSED} == set(finished)
    assert {n for n, s in status.items() if s == DONE} == set(status) - set(finished)
    after = _stamps(out)
    for n in finished:
        assert after[n] == before[n]  # same stamp, not rewritten
    rows = _csv(out)
    assert {rows[n]["status"] for n in finished} == {REUSED}
    _assert_whole(out, list(status))

    # a changed input is recomputed, the others are not
    with open(camp / finished[0] / "run.yaml", "a") as f:
        f.write("# edited\n")
    res = run_campaign(camp, out, scheduler=cluster.scheduler_address, progress=False)
    status = {r.name: r.status for r in res.results}
    assert status[finished[0]] == DONE
    assert sum(s == REUSED for s in status.values()) == 5
    assert _stamps(out)[finished[0]][0] != before[finished[0]][0]


def test_worker_killed_mid_task(runs, tmp_path, cluster):
    """SIGKILL to a worker process while it writes a pass: Dask re-runs the task on a
    worker (the nanny restarts the dead one), the campaign completes, every output whole."""
    from distributed import Client

    camp = _campaign(runs, tmp_path, 4, broken=False)
    out = tmp_path / "out"
    with Client(cluster.scheduler_address) as c:
        pids = list(c.run(os.getpid).values())
    killed = []

    def kill_when_busy():
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            d = out / "passes"
            if d.is_dir() and any(p.name.startswith(".") and ".tmp-" in p.name for p in d.iterdir()):
                os.kill(pids[0], signal.SIGKILL)  # both workers are busy: 4 tasks on 2
                killed.append(pids[0])
                return
            time.sleep(0.05)

    t = threading.Thread(target=kill_when_busy, daemon=True)
    t.start()
    res = run_campaign(camp, out, scheduler=cluster.scheduler_address, progress=False)
    t.join(5)
    assert killed, "no task was seen running"
    assert res.count(DONE) == 4 and res.count(FAILED) == 0, [r.error for r in res.results]
    rows = _csv(out)
    assert len(rows) == 4 and {r["status"] for r in rows.values()} == {DONE}
    _assert_whole(out, list(rows))
    with Client(cluster.scheduler_address) as c:
        c.wait_for_workers(2, timeout=60)  # the nanny restarted it
        assert pids[0] not in c.run(os.getpid).values()


# --- without a cluster: the campaign file and the --out rule ----------------------------------
def test_campaign_file_errors_name_the_line(tmp_path):
    p = tmp_path / "c.yaml"
    good = "format: graphmap-campaign/1\npasses:\n  - a\n"
    assert [s.name for s in load_campaign_text(good, p).passes] == ["a"]
    cases = {
        "format: graphmap-campaign/1\npasses:\n  - run: a\n    method: ekf-tc\n    pair: [a, b]\n": (3, "either"),
        "format: graphmap-campaign/1\npasses:\n  - pair: [a, b]\n    method: ekf-tc\n": (4, "fg-batch only"),
        "format: graphmap-campaign/1\npasses:\n  - a\n  - x/a\n": (4, "used twice"),
        "format: graphmap-campaign/1\npasses:\n  - run: a\n    config:\n      fg: {no_such: 1}\n": (4, "no_such"),
        "format: graphmap-campaign/1\npasses:\n  - run: a\n    config:\n      gps: {}\n": (4, "unknown section"),
        "format: graphmap-campaign/1\npasses:\n  - run: a\n    colour: red\n": (4, "unknown key"),
        "format: graphmap-campaign/2\npasses: [a]\n": (1, "format"),
        "format: graphmap-campaign/1\npasses: []\n": (2, "non-empty"),
    }
    for text, (line, what) in cases.items():
        with pytest.raises(InputError) as e:
            load_campaign_text(text, p)
        assert e.value.line == line and what in str(e.value), (text, str(e.value))


def test_out_rule(runs, tmp_path, capsys):
    """batch follows the --out rule: a directory with a user's file is never touched, an
    empty one needs --overwrite, the campaign itself cannot be the output."""
    camp = tmp_path / "c"
    camp.mkdir()
    shutil.copytree(runs / "s1", camp / "s1")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    for argv in (["--out", str(mine)], ["--out", str(mine), "--overwrite"], ["--out", str(camp)],
                 ["--out", str(tmp_path)]):
        assert main(["-q", "batch", str(camp), *argv]) == 2
        assert "graphmap: error:" in capsys.readouterr().err
    assert (mine / "notes.txt").read_text() == "keep me"
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(OutputRefused, match="--overwrite"):
        run_campaign(camp, empty, workers=1, progress=False)
    assert main(["-q", "batch", str(camp / "s1"), "--out", str(tmp_path / "o")]) == 2  # a run dir, not a campaign
    with pytest.raises(SystemExit) as e:  # argparse's exit, as for every argument error
        main(["-q", "batch", str(camp), "--out", str(tmp_path / "o"), "--workers", "2", "--scheduler",
              "tcp://127.0.0.1:1"])
    assert e.value.code == 2
    assert [p.name for p in load_campaign(camp).passes] == ["s1"]
    assert MANIFEST not in os.listdir(mine)
