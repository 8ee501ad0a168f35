"""Figures from results: plan, profile, errors along chainage, uncertainty, robust
weights, and the multi-method comparison (thesis Figs 6.22-6.24).

Figures are built on ``matplotlib.figure.Figure`` with the Agg canvas (no pyplot,
no global state, no display needed); matplotlib is imported when the first figure
is made, so importing this module is cheap. Functions named ``*_figure`` return a
Figure; ``save_png``/``png_bytes`` render it. This module consumes results only
(``Centreline``, ``Metrics``, ``TrajectoryEstimate``, the run's truth); positions
are in the estimate's local ENU frame, metres.
"""

from __future__ import annotations

import io as _stdio
import logging
from pathlib import Path

from typing import TYPE_CHECKING

import numpy as np

from graphmap.evaluate import (Centreline, ErrorSet, Metrics, arc_length, centreline, metrics,
                               slip_intervals, truth_centreline_enu, truth_trajectory_enu)
from graphmap.geodesy import LocalFrame
from graphmap.results import TrajectoryEstimate
from graphmap.rundata import Run

if TYPE_CHECKING:  # matplotlib itself is imported on the first figure (~0.25 s)
    from matplotlib.figure import Figure

log = logging.getLogger(__name__)

DPI = 110
SIGMA_BAND_K = 2.0  # bands are drawn at +/- 2 sigma
TRUTH_STYLE = dict(color="black", lw=1.2, label="truth")
EST_COLOR = "tab:blue"
BAND_COLOR = "tab:blue"


# Fixed margins [inches] instead of matplotlib's constrained layout, which cost
# ~0.9 s per `graphmap run` (it lays every figure out twice).
MARGIN_LEFT_IN, MARGIN_RIGHT_IN, MARGIN_TOP_IN, MARGIN_BOTTOM_IN, GAP_IN = 1.0, 0.25, 0.4, 0.55, 0.45


def _new_figure(w: float, h: float, nrows: int = 1, sharex: bool = False):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(w, h))
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, 1, sharex=sharex, squeeze=False)[:, 0]
    fig.subplots_adjust(left=MARGIN_LEFT_IN / w, right=1 - MARGIN_RIGHT_IN / w, top=1 - MARGIN_TOP_IN / h,
                        bottom=MARGIN_BOTTOM_IN / h, hspace=GAP_IN * nrows / (h - MARGIN_TOP_IN - MARGIN_BOTTOM_IN))
    return fig, axes


# Lines are drawn through at most this many points: a 10 inch figure at DPI is 1100 pixels
# wide, and a 16000-sample trajectory cost ~0.1 s per figure to draw (and to place the
# legend around). The thinning keeps each bucket's extremes, so peaks stay visible.
MAX_PLOT_POINTS = 2000


def thin(n: int, *ys: np.ndarray, max_points: int = MAX_PLOT_POINTS) -> np.ndarray | slice:
    """Indices (in order) of at most ~``max_points`` of ``n`` samples: the first, the last,
    and in each of equal-length buckets the samples where each of ``ys`` (arrays of length
    n) is smallest and largest. ``slice(None)`` when n is small enough already."""
    if n <= max_points or not ys:
        return slice(None)
    per_bucket = 2 * len(ys)
    n_buckets = max(1, max_points // per_bucket)
    edges = np.linspace(0, n, n_buckets + 1).astype(int)
    keep = [np.array([0, n - 1])]
    for y in ys:
        y = np.asarray(y, float)
        filled = np.where(np.isfinite(y), y, 0.0)
        for a, b in zip(edges[:-1], edges[1:]):
            if b > a:
                keep.append(np.array([a + np.argmin(filled[a:b]), a + np.argmax(filled[a:b])]))
    return np.unique(np.concatenate(keep))


PNG_COMPRESS_LEVEL = 3  # zlib level: 6 (the default) took 50 ms more for five figures, 10 % smaller


def png_bytes(fig: Figure) -> bytes:
    buf = _stdio.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI, pil_kwargs={"compress_level": PNG_COMPRESS_LEVEL})
    return buf.getvalue()


def save_png(fig: Figure, path: str | Path) -> Path:
    path = Path(path)
    path.write_bytes(png_bytes(fig))
    return path


# --- truth in the estimate's frame ---------------------------------------------------
def _truth_plan_profile(run: Run | None, frame: LocalFrame):
    """(plan points (K,3) ENU, profile chainage (K,), profile height (K,), label) or None.
    truth.csv when present (surveyed centreline), else the truth trajectory."""
    if run is None:
        return None
    tc = truth_centreline_enu(run, frame)
    if tc is not None:
        return tc[1], tc[0], tc[1][:, 2], "truth (surveyed centreline)"
    tt = truth_trajectory_enu(run, frame)
    if tt is not None:
        return tt[1], arc_length(tt[1]), tt[1][:, 2], "truth (trajectory)"
    return None


def _plan_band(cl: Centreline, k: float = SIGMA_BAND_K, idx=slice(None)) -> np.ndarray | None:
    """Polygon (2K, 2) of the +/- k sigma cross-track band around the plan line (through
    the centreline points ``idx``)."""
    if cl.sigma_p_n_m is None or len(cl.chainage_m) < 2:
        return None
    e, n = cl.p_n_m[idx, 0], cl.p_n_m[idx, 1]
    sig = cl.sigma_p_n_m[idx]
    de, dn = np.gradient(e), np.gradient(n)
    L = np.hypot(de, dn)
    L[L == 0] = 1.0
    ne, nn = -dn / L, de / L  # left normal
    s = np.sqrt((ne * sig[:, 0]) ** 2 + (nn * sig[:, 1]) ** 2)
    left = np.column_stack([e + k * s * ne, n + k * s * nn])
    right = np.column_stack([e - k * s * ne, n - k * s * nn])
    return np.vstack([left, right[::-1]])


def _gnss_enu(run: Run | None, frame: LocalFrame):
    if run is None:
        return []
    out = []
    for f in run.gnss:
        p = np.asarray(frame.geodetic_to_enu(f.lat_deg, f.lon_deg, f.h_m), float).reshape(3)
        out.append((f.name, p))
    return out


# --- single-method figures --------------------------------------------------------
def plan_figure(cl: Centreline, run: Run | None = None) -> Figure:
    """Plan (east vs north, equal aspect) of the centreline, its +/- 2 sigma band, truth
    and the GNSS fixes."""
    fig, (ax,) = _new_figure(10, 4.8)
    i_cl = thin(len(cl.chainage_m), cl.p_n_m[:, 0], cl.p_n_m[:, 1])
    band = _plan_band(cl, idx=i_cl)
    if band is not None:
        ax.fill(band[:, 0], band[:, 1], color=BAND_COLOR, alpha=0.25, lw=0,
                label=f"±{SIGMA_BAND_K:g}σ cross-track")
    tr = _truth_plan_profile(run, cl.frame)
    if tr is not None:
        i_tr = thin(len(tr[0]), tr[0][:, 0], tr[0][:, 1])
        ax.plot(tr[0][i_tr, 0], tr[0][i_tr, 1], **{**TRUTH_STYLE, "label": tr[3]})
    ax.plot(cl.p_n_m[i_cl, 0], cl.p_n_m[i_cl, 1], color=EST_COLOR, lw=1.2, label=f"estimate ({cl.method})")
    for i, (name, p) in enumerate(_gnss_enu(run, cl.frame)):
        ax.plot(p[0], p[1], "^", color="tab:red", ms=8, label="GNSS fix" if i == 0 else None)
        ax.annotate(f"GNSS {name}", (p[0], p[1]), textcoords="offset points", xytext=(4, 6), fontsize=8)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title(f"Plan — {cl.method} (local ENU at the site origin)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def profile_figure(cl: Centreline, run: Run | None = None) -> Figure:
    """Height (up) along chainage with the +/- 2 sigma band and the truth profile."""
    fig, (ax,) = _new_figure(10, 4.0)
    ch, up = cl.chainage_m, cl.p_n_m[:, 2]
    if cl.sigma_p_n_m is not None:
        su = SIGMA_BAND_K * cl.sigma_p_n_m[:, 2]
        i = thin(len(ch), up - su, up + su)
        ax.fill_between(ch[i], (up - su)[i], (up + su)[i], color=BAND_COLOR,
                        alpha=0.25, lw=0, label=f"±{SIGMA_BAND_K:g}σ height")
    tr = _truth_plan_profile(run, cl.frame)
    if tr is not None:
        i = thin(len(tr[1]), tr[2])
        ax.plot(tr[1][i], tr[2][i], **{**TRUTH_STYLE, "label": tr[3]})
    i = thin(len(ch), up)
    ax.plot(ch[i], up[i], color=EST_COLOR, lw=1.2, label=f"estimate ({cl.method})")
    if run is not None and run.surface is not None:  # the ground line (surface.csv), where it covers
        from graphmap.asbuilt import depth_of_cover

        dp = depth_of_cover(cl, run.surface, cl.frame, run.config.pipe.outer_diameter_m)
        ground_up = dp.ground_h_m - cl.h_m + up  # ellipsoidal height difference added to the centreline's up
        i = thin(len(ch), np.nan_to_num(ground_up))
        ax.plot(ch[i], ground_up[i], color="saddlebrown", lw=1.4, label="ground (surface.csv)")
    ax.set_xlabel("chainage [m]")
    ax.set_ylabel("up [m] (relative to the site origin)")
    ax.set_title(f"Profile — {cl.method}")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def _plot_error_set(ax_h, ax_v, es: ErrorSet, color: str, label: str, with_sigma: bool) -> None:
    order = np.argsort(es.chainage_m, kind="stable") if es.basis == "markers" else np.arange(len(es.chainage_m))
    sig = es.sigma_n_m[order] if with_sigma and es.sigma_n_m is not None else None
    extra = () if sig is None else (np.hypot(sig[:, 0], sig[:, 1]), sig[:, 2])
    order = order[thin(len(order), es.horizontal_m[order], es.err_n_m[order, 2], *extra)]
    ch = es.chainage_m[order]
    hor = es.horizontal_m[order]
    up = es.err_n_m[order, 2]
    style = dict(marker="o", ms=4, lw=1.0) if es.basis == "markers" else dict(lw=1.0)
    ax_h.plot(ch, hor, color=color, label=label, **style)
    ax_v.plot(ch, up, color=color, label=label, **style)
    if with_sigma and es.sigma_n_m is not None:
        sig = es.sigma_n_m[order]
        sh = SIGMA_BAND_K * np.hypot(sig[:, 0], sig[:, 1])
        ax_h.fill_between(ch, 0 * sh, sh, color=color, alpha=0.15, lw=0,
                          label=f"{SIGMA_BAND_K:g}·√(σe²+σn²) ({es.basis})")
        sv = SIGMA_BAND_K * sig[:, 2]
        ax_v.fill_between(ch, -sv, sv, color=color, alpha=0.15, lw=0,
                          label=f"±{SIGMA_BAND_K:g}σ up ({es.basis})")


def error_figure(m: Metrics) -> Figure:
    """Horizontal error and height error (estimate - truth) along chainage: the
    trajectory as a line (simulated runs), the rope marks as points."""
    fig, (ax_h, ax_v) = _new_figure(10, 6.0, nrows=2, sharex=True)
    if m.trajectory is not None:
        _plot_error_set(ax_h, ax_v, m.trajectory, "tab:blue", "along the truth trajectory", True)
    if m.markers is not None:
        _plot_error_set(ax_h, ax_v, m.markers, "tab:red", "at the rope marks",
                        m.trajectory is None)
    ax_v.axhline(0.0, color="grey", lw=0.8)
    ax_h.set_ylabel("horizontal error [m]")
    ax_v.set_ylabel("height error [m]\n(estimate − truth)")
    ax_v.set_xlabel("chainage [m] (true distance along the pipe)")
    extra = "" if m.until_s is None else f", t ≤ {m.until_s:g} s"
    ax_h.set_title(f"Error along chainage — {m.method}{extra}")
    for ax in (ax_h, ax_v):
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    ax_h.set_ylim(bottom=0.0)
    return fig


def uncertainty_figure(cl: Centreline) -> Figure | None:
    """1-sigma of east, north, up along chainage; None when the method has no sigma."""
    if cl.sigma_p_n_m is None:
        return None
    fig, (ax,) = _new_figure(10, 3.8)
    i = thin(len(cl.chainage_m), *cl.sigma_p_n_m.T)
    for j, (name, c, ls) in enumerate((("σ east", "tab:orange", "-"), ("σ north", "tab:green", "--"),
                                       ("σ up", "tab:purple", "-"))):
        ax.plot(cl.chainage_m[i], cl.sigma_p_n_m[i, j], color=c, lw=1.4, ls=ls, label=name)
    ax.set_xlabel("chainage [m]")
    ax.set_ylabel("1σ position uncertainty [m]")
    ax.set_title(f"Uncertainty along chainage — {cl.method}")
    ax.set_ylim(bottom=0.0)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def weights_figure(estimates: list[TrajectoryEstimate], threshold: float = 0.5) -> Figure | None:
    """Robust weight of each odometer measurement along time, with the slip threshold
    and the detected slips shaded; None when no estimate has weights."""
    with_w = [e for e in estimates if e.robust_weights is not None and len(e.robust_weights.t_s)]
    if not with_w:
        return None
    fig, (ax,) = _new_figure(10, 3.8)
    colors = _colors(len(with_w))
    for est, c in zip(with_w, colors):
        rw = est.robust_weights
        ax.plot(rw.t_s, rw.weight, color=c, lw=1.0, label=est.method)
        for a, b in slip_intervals(est, threshold):
            ax.axvspan(a, b, color=c, alpha=0.15, lw=0)
    ax.axhline(threshold, color="tab:red", ls="--", lw=0.8, label=f"slip threshold {threshold:g}")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("robust weight [0..1]")
    ax.set_title("Robust weights of the odometer measurements (shaded: weight < threshold)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    return fig


def bends_figure(cl: Centreline, run: Run, est: TrajectoryEstimate) -> Figure:
    """Curvature (with bend radius on the right axis labels) and bending strain along chainage,
    +/- 2 sigma from the joint posterior where the method has it, and the run.yaml limits."""
    from graphmap.asbuilt import bend_profile

    pipe = run.config.pipe
    b = bend_profile(cl, est, pipe)
    strain = b.strain is not None
    fig, axes = _new_figure(10, 6.0 if strain else 3.6, nrows=2 if strain else 1, sharex=True)
    s, k = b.chainage_m, b.curvature_per_m
    ax = axes[0]
    if b.sigma_curvature_per_m is not None:
        sk = SIGMA_BAND_K * b.sigma_curvature_per_m
        ax.fill_between(s, np.maximum(k - sk, 0), k + sk, color=BAND_COLOR, alpha=0.25, lw=0,
                        label=f"±{SIGMA_BAND_K:g}σ (joint posterior)")
    ax.plot(s, k, color=EST_COLOR, lw=1.2, label=f"curvature over {b.span_m:g} m ({cl.method})")
    if pipe.min_bend_radius_m is not None:
        ax.axhline(1.0 / pipe.min_bend_radius_m, color="tab:red", ls="--",
                   label=f"limit: R = {pipe.min_bend_radius_m:g} m")
    ax.set_ylabel("curvature [1/m]\n(bend radius = 1/curvature)")
    title = "Curvature / bend radius" + ("" if b.sigma_curvature_per_m is not None else " (σ not available)")
    ax.set_title(title)
    if strain:
        e = 100 * b.strain
        a2 = axes[1]
        if b.sigma_strain is not None:
            se = 100 * SIGMA_BAND_K * b.sigma_strain
            a2.fill_between(s, np.maximum(e - se, 0), e + se, color=BAND_COLOR, alpha=0.25, lw=0,
                            label=f"±{SIGMA_BAND_K:g}σ")
        a2.plot(s, e, color=EST_COLOR, lw=1.2, label=f"bending strain (D = {pipe.outer_diameter_m:g} m)")
        if pipe.max_bending_strain is not None:
            a2.axhline(100 * pipe.max_bending_strain, color="tab:red", ls="--",
                       label=f"limit {100 * pipe.max_bending_strain:g} %")
        a2.set_ylabel("bending strain [%]")
    axes[-1].set_xlabel("chainage [m]")
    for a in axes:
        a.grid(True, alpha=0.3)
        a.legend(loc="upper left", fontsize=8)
    return fig


METHOD_FIGURES = ("plan", "profile", "error_chainage", "uncertainty", "robust_weights", "bends")


def method_figure_stems(cl: Centreline, m: Metrics | None, est: TrajectoryEstimate | None = None) -> list[str]:
    """The file stems of the figures that apply to one method's results, in
    ``METHOD_FIGURES`` order: the error figure needs truth, the uncertainty figure sigma,
    the weights figure robust weights."""
    out = ["plan", "profile"]
    if m is not None and m.primary is not None:
        out.append("error_chainage")
    if cl.sigma_p_n_m is not None:
        out.append("uncertainty")
    if est is not None and est.robust_weights is not None and len(est.robust_weights.t_s):
        out.append("robust_weights")
    if est is not None and cl.length_m > 0:
        out.append("bends")
    return out


def method_figure(stem: str, cl: Centreline, run: Run | None, m: Metrics | None,
                  est: TrajectoryEstimate | None = None) -> Figure:
    """One of ``method_figure_stems``' figures."""
    if stem == "plan":
        return plan_figure(cl, run)
    if stem == "profile":
        return profile_figure(cl, run)
    if stem == "error_chainage":
        return error_figure(m)
    if stem == "uncertainty":
        return uncertainty_figure(cl)
    if stem == "robust_weights":
        return weights_figure([est])
    if stem == "bends":
        return bends_figure(cl, run, est)
    raise ValueError(f"unknown figure {stem!r}; choose from {', '.join(METHOD_FIGURES)}")


def method_png(stem: str, cl: Centreline, run: Run | None, m: Metrics | None,
               est: TrajectoryEstimate | None = None) -> bytes:
    """``method_figure`` rendered to PNG bytes."""
    return png_bytes(method_figure(stem, cl, run, m, est))


def method_figures(cl: Centreline, run: Run | None, m: Metrics | None,
                   est: TrajectoryEstimate | None = None) -> dict[str, Figure]:
    """All figures for one method, keyed by file stem (plan, profile, error_chainage,
    uncertainty, robust_weights); figures that do not apply are left out."""
    return {stem: method_figure(stem, cl, run, m, est) for stem in method_figure_stems(cl, m, est)}


# --- comparison (thesis Figs 6.22-6.24) ------------------------------------------------
def _colors(n: int) -> list:
    from matplotlib import colormaps
    cmap = colormaps["tab10"]
    return [cmap(i % 10) for i in range(n)]


def comparison_figures(out_dir: str | Path, run: Run,
                       estimates: list[TrajectoryEstimate]) -> list[Path]:
    """Write the comparison figures of several methods on one run into ``out_dir``:
    comparison_plan.png, comparison_profile.png (all centrelines over the truth),
    comparison_horizontal_error.png, comparison_height_error.png (when the run has
    truth), comparison_robust_weights.png (when any method has weights). Returns the
    paths written."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not estimates:
        return []
    frame = estimates[0].frame
    cls = [centreline(e, None) for e in estimates]
    mets = [metrics(e, run, cl=c) for e, c in zip(estimates, cls)]
    colors = _colors(len(estimates))
    tr = _truth_plan_profile(run, frame)
    paths = []

    fig, (ax,) = _new_figure(10, 5.0)
    if tr is not None:
        i = thin(len(tr[0]), tr[0][:, 0], tr[0][:, 1])
        ax.plot(tr[0][i, 0], tr[0][i, 1], **{**TRUTH_STYLE, "lw": 2.0, "label": tr[3]})
    for cl, c in zip(cls, colors):
        p = frame.geodetic_to_enu(cl.lat_deg, cl.lon_deg, cl.h_m) if cl.frame != frame else cl.p_n_m
        i = thin(len(p), p[:, 0], p[:, 1])
        ax.plot(p[i, 0], p[i, 1], color=c, lw=1.1, label=cl.method)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_title("Plan — all methods over the truth")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    paths.append(save_png(fig, out_dir / "comparison_plan.png"))

    fig, (ax,) = _new_figure(10, 4.0)
    if tr is not None:
        i = thin(len(tr[1]), tr[2])
        ax.plot(tr[1][i], tr[2][i], **{**TRUTH_STYLE, "lw": 2.0, "label": tr[3]})
    for cl, c in zip(cls, colors):
        i = thin(len(cl.chainage_m), cl.p_n_m[:, 2])
        ax.plot(cl.chainage_m[i], cl.p_n_m[i, 2], color=c, lw=1.1, label=cl.method)
    ax.set_xlabel("chainage [m]")
    ax.set_ylabel("up [m] (relative to the site origin)")
    ax.set_title("Profile — all methods over the truth")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    paths.append(save_png(fig, out_dir / "comparison_profile.png"))

    if any(m is not None and m.primary is not None for m in mets):
        for stem, title, ylabel, get in (
                ("comparison_horizontal_error", "Horizontal error along chainage",
                 "horizontal error [m]", lambda es: es.horizontal_m),
                ("comparison_height_error", "Height error along chainage",
                 "height error [m] (estimate − truth)", lambda es: es.err_n_m[:, 2])):
            fig, (ax,) = _new_figure(10, 4.0)
            bases = set()
            for m, c in zip(mets, colors):
                es = None if m is None else m.primary
                if es is None:
                    continue
                bases.add(es.basis)
                o = np.argsort(es.chainage_m, kind="stable")
                o = o[thin(len(o), get(es)[o])]
                style = dict(marker="o", ms=3.5) if es.basis == "markers" else {}
                ax.plot(es.chainage_m[o], get(es)[o], color=c, lw=1.0, label=m.method, **style)
            if stem.endswith("height_error"):
                ax.axhline(0.0, color="grey", lw=0.8)
            ax.set_xlabel("chainage [m] (true distance along the pipe)")
            ax.set_ylabel(ylabel)
            where = {"markers": "rope marks", "trajectory": "truth trajectory"}
            ax.set_title(f"{title} (at the {' / '.join(where[b] for b in sorted(bases))})")
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize=8)
            paths.append(save_png(fig, out_dir / f"{stem}.png"))

    w = weights_figure(estimates)
    if w is not None:
        paths.append(save_png(w, out_dir / "comparison_robust_weights.png"))
    log.info("wrote %d comparison figures to %s", len(paths), out_dir)
    return paths
