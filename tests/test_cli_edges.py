"""The command line's rough edges (issue 13): options after the command, --version,
negative seeds, the same pass given twice, numpy reprs in messages, the online log,
the KML's altitude mode. Every error is one line and exit 2."""

from __future__ import annotations

import logging
import xml.etree.ElementTree as ET
from types import SimpleNamespace

import pytest

from graphmap import io, pipeline
from graphmap.cli import _parser, main
from graphmap.errors import InputError
from graphmap.evaluate import centreline
from graphmap.outputs import KML_NS, centreline_kml
from test_evaluate import make_estimate, make_run


def one_line_error(capsys, *words) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("graphmap: error: "), err
    for w in words:
        assert w in err[0], err[0]
    return err[0]


@pytest.mark.parametrize("argv, verbose, quiet", [
    (["-q", "run", "R", "--out", "o"], False, True),
    (["run", "R", "--out", "o", "-q"], False, True),
    (["run", "-v", "R", "--out", "o"], True, False),
    (["-v", "compare", "R", "--out", "o"], True, False),
    (["import", "log", "x", "--spec", "s", "--out", "o", "-q"], False, True),
    (["simulate", "c", "--out", "o"], False, False),
])
def test_verbosity_before_or_after_the_command(argv, verbose, quiet):
    args = _parser().parse_args(argv)
    assert (getattr(args, "verbose", False), getattr(args, "quiet", False)) == (verbose, quiet)


def test_version(capsys):
    from importlib.metadata import version

    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"graphmap {version('graphmap')}"


@pytest.mark.parametrize("seed", ["-1", "x"])
def test_a_bad_seed_is_one_line(capsys, seed):
    with pytest.raises(SystemExit) as exc:
        main(["simulate", "configs/thesis_w_pipe.yaml", "--out", "x", "--seed", seed])
    assert exc.value.code == 2
    one_line_error(capsys, "--seed")


def test_the_same_pass_twice_is_refused(tmp_path, capsys):
    (tmp_path / "R").mkdir()
    (tmp_path / "link").symlink_to(tmp_path / "R")
    for second in (str(tmp_path / "R"), str(tmp_path / "R") + "/", str(tmp_path / "R" / ".." / "R"),
                   str(tmp_path / "link")):
        with pytest.raises(SystemExit) as exc:
            main(["run", str(tmp_path / "R"), second, "--out", str(tmp_path / "out")])
        assert exc.value.code == 2
        one_line_error(capsys, "same pass")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["R", "link"]


def test_messages_show_plain_numbers_not_numpy_reprs(tmp_path):
    p = tmp_path / "odometer.csv"
    p.write_text("t,count\n0.0,0\n9.98,1\n9.5,2\n")
    with pytest.raises(InputError) as exc:
        io.read_odometer(p)
    msg = str(exc.value)
    assert "np." not in msg and "9.5 goes backwards after 9.98" in msg and "odometer.csv:4:" in msg


def test_online_log_names_the_output_directory_and_counts_every_file(tmp_path, caplog, monkeypatch):
    import graphmap.figure_workers as fw
    import graphmap.online

    run = make_run()
    monkeypatch.setattr(pipeline, "load_run", lambda d: run)  # the synthetic run, as loaded
    monkeypatch.setattr(graphmap.online, "live_replay", lambda run, *a, **k: SimpleNamespace(
        estimate=make_estimate(run, method="fg-isam2"), csv_text="t\n0.0\n"))
    monkeypatch.setattr(fw, "method_png", lambda stem, *args: b"png " + stem.encode())
    (tmp_path / "R").mkdir()
    out = tmp_path / "out"
    with caplog.at_level(logging.INFO, logger="graphmap"):
        assert main(["online", str(tmp_path / "R"), "--out", str(out), "--figure-workers", "0"]) == 0
    messages = [r.getMessage() for r in caplog.records]
    assert not [m for m in messages if ".tmp-" in m], messages
    n = len([p for p in out.iterdir() if p.name != ".graphmap-output.json"])
    assert f"online: wrote {n} files to {out}" in messages
    assert (out / "online.csv").stat().st_mode & 0o777 == 0o644  # shareable like the rest


def test_kml_altitudes_are_absolute_and_their_reference_is_said():
    run = make_run()
    cl = centreline(make_estimate(run), run.config.output.crs)
    root = ET.fromstring(centreline_kml(cl, "r"))
    ns = {"k": KML_NS}
    modes = {e.text for e in root.iter(f"{{{KML_NS}}}altitudeMode")}
    assert modes == {"absolute"}
    desc = root.find("k:Document/k:description", ns).text
    assert "EGM96" in desc or "ellipsoidal" in desc
    line = root.find("k:Document/k:Placemark/k:LineString/k:coordinates", ns).text.split()
    h = [float(c.split(",")[2]) for c in line]
    if "NOT above mean sea level" in desc:  # no geoid grid: the ellipsoidal heights as they are
        assert h == pytest.approx(list(cl.h_m), abs=1e-4)
    else:
        assert h != pytest.approx(list(cl.h_m), abs=1.0)  # the geoid moved them
