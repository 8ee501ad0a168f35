"""Property-based: random garbage in any input file gives a clean InputError (or, when
the garbage happens to be valid, a complete result) -- never another exception, and
never a half-written run directory or gnss.csv."""

from __future__ import annotations

import tempfile
from pathlib import Path

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from import_gnss_fixtures import ENTRY_POS, EXIT_NMEA

from graphmap.errors import InputError
from graphmap.importers import import_log, import_nmea, import_rtklib_pos
from graphmap.importers.spec import load_import_spec
from graphmap.outdir import MANIFEST

CONFIGS = Path(__file__).resolve().parents[2] / "configs"
SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])

WS_LINES = [f"{(65500 + 3 * k) % 65536} -9.80{k % 10} 0.0{k % 7} 0.1 0.5 -0.25 1.{k}" for k in range(30)]
XSENS_LINES = ["// General information:", "//  MT Manager version: 2022.2.0",
               "PacketCounter,SampleTimeFine,Acc_X,Acc_Y,Acc_Z,Gyr_X,Gyr_Y,Gyr_Z"] + [
    f"{k},{4294967000 + 100 * k},0.0{k % 9},-0.01,9.8{k % 10},0.001,-0.002,0.00{k % 10}" for k in range(30)]

# text that looks like log content: digits, separators, signs, exponents, junk and unicode
FIELDISH = st.text(alphabet=st.sampled_from(list("0123456789 .,-+eE\t;:/*$%nafiNA_x\r\x00") + ["é", "١", "\u2028"]),
                   max_size=60)
GARBAGE = st.one_of(FIELDISH, st.text(max_size=60))


def _edit(lines: list[str], data) -> str:
    lines = list(lines)
    for _ in range(data.draw(st.integers(1, 3))):
        i = data.draw(st.integers(0, len(lines)))
        op = data.draw(st.sampled_from(["replace", "insert", "append_to", "delete"]))
        junk = data.draw(GARBAGE)
        if op == "insert" or i == len(lines):
            lines.insert(i, junk)
        elif op == "replace":
            lines[i] = junk
        elif op == "append_to":
            lines[i] = lines[i] + junk
        elif len(lines) > 1:
            del lines[i]
    return "\n".join(lines) + "\n"


def _check_log_import(text: str, spec: Path) -> None:
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        log = d / "log.txt"
        log.write_text(text, encoding="utf-8")
        out = d / "run"
        try:
            report = import_log(log, spec, out)
        except InputError as exc:
            assert str(exc)  # renders "path:line: message"
            assert not out.exists()
        else:
            # every file the report names, and graphmap's output manifest (graphmap.outdir)
            assert sorted(p.name for p in out.iterdir()) == sorted(list(report.files) + [MANIFEST])
        assert sorted(p.name for p in d.iterdir()) == sorted(["log.txt"] + (["run"] if out.exists() else []))


@SETTINGS
@given(st.data())
def test_garbage_in_whitespace_log(data):
    _check_log_import(_edit(WS_LINES, data), CONFIGS / "import_whitespace_200hz.yaml")


@SETTINGS
@given(st.data())
def test_garbage_in_xsens_export(data):
    _check_log_import(_edit(XSENS_LINES, data), CONFIGS / "import_xsens_mtmanager.yaml")


@SETTINGS
@given(st.binary(max_size=300))
def test_random_bytes_as_log(blob):
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        (d / "log.bin").write_bytes(blob)
        try:
            import_log(d / "log.bin", CONFIGS / "import_whitespace_200hz.yaml", d / "run")
        except InputError:
            assert not (d / "run").exists()


def _check_gnss_import(text: str, fn, name: str) -> None:
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        src = d / name
        src.write_text(text, encoding="utf-8")
        run = d / "run"
        run.mkdir()
        try:
            rep = fn(src, "entry", run)
        except InputError as exc:
            assert str(exc)
            assert list(run.iterdir()) == []
        else:
            assert [p.name for p in run.iterdir()] == ["gnss.csv"]
            assert rep.fix.sigma_enu_m.min() > 0


@SETTINGS
@given(st.data())
def test_garbage_in_rtklib_pos(data):
    _check_gnss_import(_edit(ENTRY_POS.splitlines(), data), import_rtklib_pos, "entry.pos")


@SETTINGS
@given(st.data())
def test_garbage_in_nmea(data):
    _check_gnss_import(_edit(EXIT_NMEA.splitlines(), data), import_nmea, "exit.nmea")


@SETTINGS
@given(st.data())
def test_garbage_in_spec(data):
    base = (CONFIGS / "import_xsens_mtmanager.yaml").read_text().splitlines()
    text = _edit(base, data)
    with tempfile.TemporaryDirectory() as d:
        p = Path(d) / "spec.yaml"
        p.write_text(text, encoding="utf-8")
        try:
            load_import_spec(p)
        except InputError as exc:
            assert exc.path == str(p)
