"""``graphmap`` command line: a thin layer over graphmap.pipeline.

Exit codes: 0 success, 2 bad input (the message names file and line), 1 other failure.
"""

from __future__ import annotations

import argparse
import gc
import logging
import sys

from graphmap.errors import InputError

log = logging.getLogger("graphmap")


def _figure_workers_option(s: argparse.ArgumentParser) -> None:
    from graphmap.figure_workers import DEFAULT_WORKERS

    s.add_argument("--figure-workers", type=int, default=DEFAULT_WORKERS, metavar="N",
                   help=f"processes that draw the figures, started before the estimate so that they load "
                        f"matplotlib meanwhile (default {DEFAULT_WORKERS}; 0: draw them in this process)")


def _parser() -> argparse.ArgumentParser:
    from graphmap.pipeline import DEFAULT_METHOD, METHODS

    p = argparse.ArgumentParser(prog="graphmap", description="Map a buried pipe's 3-D centreline from one "
                                "pass of an IMU + odometer probe with GNSS at both ends.")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    p.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("demo", help="simulate the thesis's reference pipe, estimate it with every method, "
                       "write results and figures")
    s.add_argument("--out", default="graphmap-demo", help="output directory (default: ./graphmap-demo)")

    s = sub.add_parser("simulate", help="write a simulated run directory (and its return pass, if configured)")
    s.add_argument("config", help="simulator YAML (e.g. configs/thesis_w_pipe.yaml)")
    s.add_argument("--out", required=True, help="run directory to write; a return pass goes to OUT-return")
    s.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    s.add_argument("--ideal", action="store_true", help="turn every sensor error off")
    s.add_argument("--overwrite", action="store_true", help="replace an existing run directory")

    s = sub.add_parser("run", help="estimate the centreline of one run (or of two passes, A->B and B->A)")
    s.add_argument("run_dir", nargs="+", metavar="RUN_DIR",
                   help="run directory; a second one (the return pass) is fused with the first (fg-batch)")
    s.add_argument("--out", required=True, help="output directory (replaced if it exists)")
    s.add_argument("--method", default=DEFAULT_METHOD, choices=METHODS, help=f"default {DEFAULT_METHOD}")
    s.add_argument("--config", help="estimator options YAML (see configs/estimators.yaml)")
    _figure_workers_option(s)

    s = sub.add_parser("online", help="replay a run as a live stream through iSAM2 (the operator's view): "
                       "online.csv logs every incremental estimate and its latency")
    s.add_argument("run_dir")
    s.add_argument("--out", required=True, help="output directory (replaced if it exists)")
    s.add_argument("--realtime", action="store_true", help="replay at the speed of the survey "
                   "(default: as fast as possible)")
    s.add_argument("--config", help="estimator options YAML (sections fg, online)")
    _figure_workers_option(s)

    s = sub.add_parser("compare", help="every method on one run: a table like thesis Table 6.2, and plots")
    s.add_argument("run_dir")
    s.add_argument("--out", required=True)
    s.add_argument("--config", help="estimator options YAML")
    _figure_workers_option(s)

    s = sub.add_parser("import", help="convert instrument logs into a run directory")
    imp = s.add_subparsers(dest="kind", required=True, metavar="KIND")
    i = imp.add_parser("log", help="a delimited IMU/odometer text log, described by a column-map spec")
    i.add_argument("input")
    i.add_argument("--spec", required=True, help="column-map spec YAML (see configs/import_spec_example.yaml)")
    i.add_argument("--out", required=True, help="run directory to write")
    i.add_argument("--overwrite", action="store_true")
    for kind, helptext in (("rtklib-pos", "an RTKLIB .pos solution of a still occupation"),
                           ("nmea", "NMEA GGA sentences of a still occupation")):
        i = imp.add_parser(kind, help=helptext + "; adds/replaces a row of RUN_DIR/gnss.csv")
        i.add_argument("input")
        i.add_argument("--name", required=True, help="entry, exit, or a control point's name")
        i.add_argument("--out", required=True, help="run directory whose gnss.csv gets the row")
        i.add_argument("--t", type=float, default=None, dest="t_s",
                       help="tie the fix to this time [s] on the run clock (default: first/last still period)")
    return p


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _dispatch(args) -> None:
    from graphmap import pipeline

    if args.command == "demo":
        pipeline.demo(args.out, progress=_progress)
    elif args.command == "simulate":
        for path in pipeline.simulate_to_dir(args.config, args.out, args.seed, args.ideal, args.overwrite):
            _progress(f"wrote {path}")
    elif args.command == "run":
        est = pipeline.run_method(args.run_dir, args.out, args.method, args.config, args.figure_workers)
        _progress(f"{est.method}: estimated in {est.runtime_s:.2f} s; results in {args.out}")
    elif args.command == "online":
        from graphmap.online import format_progress

        est = pipeline.online_replay(args.run_dir, args.out, args.config, args.realtime,
                                     progress=None if args.quiet else lambda live: _progress(format_progress(live)),
                                     figure_workers=args.figure_workers)
        _progress(f"{est.method}: final estimate after {est.runtime_s:.2f} s; results in {args.out}")
    elif args.command == "compare":
        comp = pipeline.compare(args.run_dir, args.out, config_path=args.config, progress=_progress,
                                figure_workers=args.figure_workers)
        print(comp.table_markdown)
    elif args.command == "import":
        from graphmap import importers

        if args.kind == "log":
            report = importers.import_log(args.input, args.spec, args.out, overwrite=args.overwrite)
        elif args.kind == "rtklib-pos":
            report = importers.import_rtklib_pos(args.input, args.name, args.out, t_s=args.t_s)
        else:
            report = importers.import_nmea(args.input, args.name, args.out, t_s=args.t_s)
        print(report.summary() if hasattr(report, "summary") else report)


def main(argv: list[str] | None = None) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.command == "run" and len(args.run_dir) > 2:
        parser.error("run: give one run directory, or two (the A->B pass and the B->A pass back)")
    if args.command == "run" and len(args.run_dir) == 2 and args.method != "fg-batch":
        parser.error(f"run: two passes are fused by fg-batch only, not {args.method}")
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        _dispatch(args)
    except InputError as exc:
        print(f"graphmap: error: {exc}", file=sys.stderr)
        return 2
    except FileExistsError as exc:
        print(f"graphmap: error: {exc}", file=sys.stderr)
        return 2
    return 0


def entry() -> None:
    """The ``graphmap`` console script: ``main()``, then exit without the interpreter's
    final cyclic garbage collection (every output is written and closed by then; the
    collection over a solved graph's objects took ~0.1 s of a 2 s ``graphmap run``)."""
    code = main()
    gc.freeze()
    sys.exit(code)


if __name__ == "__main__":
    entry()
