"""Tests of graphmap.report and the figures: report.html is self-contained (no
http(s) src/href, images are data: URIs), parses, and carries the sections."""

from __future__ import annotations

import base64
import math
import re
from html.parser import HTMLParser

import numpy as np

from graphmap.evaluate import centreline, metrics
from graphmap.outputs import write_method_outputs
from graphmap.plots import comparison_figures, method_figures, png_bytes
from graphmap.report import render_report
from graphmap.results import OdometerCalibration, RobustWeights, SolverStage
from graphmap.rundata import SimulationTruth
from test_evaluate import make_estimate, make_run


class _Collect(HTMLParser):
    def __init__(self):
        super().__init__()
        self.tags: list[tuple[str, dict]] = []
        self.text: list[str] = []
        self.stack: list[str] = []

    def handle_starttag(self, tag, attrs):
        self.tags.append((tag, dict(attrs)))
        if tag not in ("img", "meta", "br"):
            self.stack.append(tag)

    def handle_endtag(self, tag):
        assert self.stack and self.stack[-1] == tag, f"unbalanced </{tag}>"
        self.stack.pop()

    def handle_data(self, data):
        self.text.append(data)


def _parse(page: str) -> _Collect:
    p = _Collect()
    p.feed(page)
    p.close()
    assert p.stack == [], f"unclosed tags {p.stack}"
    return p


def _rich_case():
    st = SimulationTruth(0.013, math.radians(0.5), math.radians(-0.3), np.zeros(3), np.zeros(3),
                         ((50.0, 52.0),), ((0.0, 30.0),))
    run = make_run(sim_truth=st)
    t = make_estimate(run).t_s
    w = np.where((t > 50) & (t < 52), 0.1, 1.0)
    cal = OdometerCalibration(0.012, math.radians(0.45), math.radians(-0.2), 0.001, 0.001, 0.002)
    est = make_estimate(run, (0.0, 0.1, 0.0), sigma=0.1, calibration=cal, weights=RobustWeights(t, w))
    return run, est


def test_report_is_self_contained_and_parses(tmp_path):
    run, est = _rich_case()
    out = write_method_outputs(tmp_path / "o", run, est, {"method": "fg-batch"})
    page = (out / "report.html").read_text(encoding="utf-8")
    p = _parse(page)
    assert not re.search(r"""(src|href)\s*=\s*["']?\s*(https?:)?//""", page, re.I)
    assert not any(t == "script" for t, _ in p.tags)
    assert not any(t == "link" for t, _ in p.tags)
    imgs = [a for t, a in p.tags if t == "img"]
    assert len(imgs) == 6  # plan, profile, error, uncertainty, weights, bends
    for a in imgs:
        assert a["src"].startswith("data:image/png;base64,")
        assert base64.b64decode(a["src"].split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    text = " ".join(p.text)
    for needle in ("Summary", "Plan and profile", "Errors against the truth", "Calibration estimates",
                   "Still periods and slips", "0.00–30.00 s", "50.10–51.90 s", "0.01200", "0.450°"):
        assert needle in text, needle
    # run name with HTML metacharacters is escaped, not interpreted
    assert "w-pipe &lt;test&gt; &amp; co" in page and "<test>" not in page


def test_report_error_table_values():
    run, est = _rich_case()
    cl = centreline(est, run.config.output.crs)
    m = metrics(est, run, cl=cl)
    page = render_report(run, est, cl, m, {})
    text = " ".join(_parse(page).text)
    # N row at the rope marks: RMS, Min, Max, Mean = 0.100
    assert re.search(r"N\s*0\.100\s*0\.100\s*0\.100\s*0\.100", text)


def test_report_requirement_verdicts():
    run = make_run()
    est = make_estimate(run, (0.0, 0.2, 0.0))  # 0.20 m everywhere; 0.5 % of 30 m = 0.15 m
    cl = centreline(est, None)
    text = " ".join(_parse(render_report(run, est, cl, metrics(est, run, cl=cl), {})).text)
    req = re.sub(r"\s+", " ", text.split("Requirements", 1)[1])
    assert req.startswith(" 10 cm: not met ; 30 cm: met ; 0.5 % of length (0.150 m): not met")


def test_report_without_truth_says_so():
    run = make_run(with_trajectory=False, with_truth_csv=False)
    est = make_estimate(run)
    cl = centreline(est, None)
    page = render_report(run, est, cl, None, {})
    text = " ".join(_parse(page).text)
    assert "no truth for this run" in text
    assert "Errors against the truth" not in text
    assert "does not estimate the odometer calibration" in text


def test_method_figures_have_labels_legends_and_equal_plan():
    run, est = _rich_case()
    cl = centreline(est, None)
    figs = method_figures(cl, run, metrics(est, run, cl=cl), est)
    assert set(figs) == {"plan", "profile", "error_chainage", "uncertainty", "robust_weights", "bends"}
    plan = figs["plan"].axes[0]
    assert plan.get_aspect() == 1.0
    assert plan.get_xlabel() == "east [m]" and plan.get_ylabel() == "north [m]"
    labels = [t.get_text() for t in plan.get_legend().get_texts()]
    assert any(lbl.startswith("truth") for lbl in labels) and "estimate (fg-batch)" in labels
    for fig in figs.values():
        for ax in fig.axes:
            assert "[" in ax.get_ylabel() and ax.get_legend() is not None
        assert png_bytes(fig)[:4] == b"\x89PNG"


def test_comparison_figures_written(tmp_path):
    run, est = _rich_case()
    lc = make_estimate(run, (0.2, 0.3, 0.1), method="ekf-lc")
    paths = comparison_figures(tmp_path / "cmp", run, [lc, est])
    assert [p.name for p in paths] == ["comparison_plan.png", "comparison_profile.png",
                                       "comparison_horizontal_error.png", "comparison_height_error.png",
                                       "comparison_robust_weights.png"]
    assert all(p.read_bytes()[:4] == b"\x89PNG" for p in paths)


def test_report_remarks_render_the_solver_stages_then_the_notes(tmp_path):
    import dataclasses

    run, est = _rich_case()
    est = dataclasses.replace(est, notes=("position sigma between keyframes interpolated linearly",),
                              stages=(SolverStage("final", "LM", 5, False, kernel="tukey", quantisation="state",
                                                  error_before=1421.0, error_after=1399.55, downweighted=13),))
    page = render_report(run, est, centreline(est, None), metrics(est, run), {})
    text = " ".join(_parse(page).text)
    i = text.index("final (tukey, quantisation state): 5 LM iterations, error 1421 -> 1400 (not converged)")
    j = text.index("13 odometer increment(s) down-weighted below 0.5 (slip?)")
    assert i < j < text.index("position sigma between keyframes interpolated linearly")
