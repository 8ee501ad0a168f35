"""``graphmap`` command line: a thin layer over graphmap.pipeline.

Exit codes (every failure is one line on stderr, ``graphmap: error: ...``):

====  ===========================================================================
0     success
1     other failure (e.g. the disk filled up while writing)
2     bad input (the message names file and line), a bad argument, or an ``--out``
      the output rule refuses (``graphmap.outdir``)
3     the result's quality verdict is FAIL (``graphmap.integrity``; ``run``, ``online``,
      ``compare``: any method): the outputs are written all the same, for a look;
      the verdict's line ``quality: FAIL: ...`` is on stderr and in report.html;
      ``batch``: any pass's verdict is FAIL or any pass failed (campaign.csv says
      which and why; the other passes and the summary are written all the same)
129   stopped by SIGHUP   (128 + the signal's number, as shells report it)
130   stopped by SIGINT (Ctrl-C)
143   stopped by SIGTERM
====  ===========================================================================

On a signal nothing is left behind: the temporary output directory is removed, the
figure workers are stopped, and an existing output is left as it was.
"""

from __future__ import annotations

import argparse
import gc
import logging
import os
import signal
import sys

from graphmap.errors import InputError

log = logging.getLogger("graphmap")

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_BAD_INPUT = 2
EXIT_QUALITY_FAIL = 3
STOP_SIGNALS = tuple(getattr(signal, n) for n in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, n))


class Interrupted(BaseException):
    """Raised in the main thread by a stop signal (SIGINT, SIGTERM, SIGHUP). A
    BaseException, like KeyboardInterrupt, so that no ``except Exception`` swallows it
    and every cleanup (``graphmap.io.atomic_directory``,
    ``graphmap.figure_workers.FigureWorkers``) runs on the way out."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def _on_stop_signal(signum, frame) -> None:
    for s in STOP_SIGNALS:  # a second signal must not interrupt the cleanup the first one started
        signal.signal(s, signal.SIG_IGN)
    raise Interrupted(signum)


def _non_negative_int(text: str) -> int:
    """argparse type of --seed (numpy's generators need seeds >= 0) and --figure-workers."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"must be 0 or positive, got {n}")
    return n


def _positive_int(text: str) -> int:
    """argparse type of --workers."""
    n = _non_negative_int(text)
    if n == 0:
        raise argparse.ArgumentTypeError("must be 1 or more, got 0")
    return n


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("graphmap")
    except PackageNotFoundError:
        from graphmap import __version__

        return __version__


class _Parser(argparse.ArgumentParser):
    """argparse with one-line errors (``graphmap: error: ...``, exit 2) instead of usage + error."""

    def error(self, message: str):
        where = self.prog.removeprefix("graphmap").strip()
        self.exit(EXIT_BAD_INPUT, f"graphmap: error: {where + ': ' if where else ''}{message} "
                                  f"(see {self.prog} --help)\n")


def _figure_workers_option(s: argparse.ArgumentParser) -> None:
    from graphmap.figure_workers import DEFAULT_WORKERS

    s.add_argument("--figure-workers", type=_non_negative_int, default=DEFAULT_WORKERS, metavar="N",
                   help=f"processes that draw the figures, started before the estimate so that they load "
                        f"matplotlib meanwhile (default {DEFAULT_WORKERS}; 0: draw them in this process)")


def _parser() -> argparse.ArgumentParser:
    from graphmap.pipeline import DEFAULT_METHOD, METHODS

    # -v/-q before or after the command: the subcommands' copies default to SUPPRESS, so
    # they do not reset what was given before the command
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS, help="debug logging")
    common.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                        help="only warnings and errors")
    overwrite = ("replace an existing --out that the output rule allows to be replaced (see the README, "
                 "'Command line'); a directory holding anything graphmap did not write is never replaced")
    p = _Parser(prog="graphmap", description="Map a buried pipe's 3-D centreline from one "
                "pass of an IMU + odometer probe with GNSS at both ends.")
    p.add_argument("--version", action="version", version=f"graphmap {_version()}")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    p.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND", parser_class=_Parser)

    s = sub.add_parser("demo", parents=[common], help="simulate the thesis's reference pipe, estimate it with every method, "
                       "write results and figures")
    s.add_argument("--out", default="graphmap-demo", help="output directory (default: ./graphmap-demo); "
                   "a demo's earlier output is replaced")
    s.add_argument("--overwrite", action="store_true", help=overwrite)

    s = sub.add_parser("simulate", parents=[common], help="write a simulated run directory (and its return pass, if configured)")
    s.add_argument("config", help="simulator YAML (e.g. configs/thesis_w_pipe.yaml)")
    s.add_argument("--out", required=True, help="run directory to write; a return pass goes to OUT-return")
    s.add_argument("--seed", type=_non_negative_int, default=0, help="random seed, 0 or positive (default 0)")
    s.add_argument("--ideal", action="store_true", help="turn every sensor error off")
    s.add_argument("--overwrite", action="store_true", help="replace an existing run directory (" + overwrite + ")")

    s = sub.add_parser("run", parents=[common], help="estimate the centreline of one run (or of two passes, A->B and B->A)")
    s.add_argument("run_dir", nargs="+", metavar="RUN_DIR",
                   help="run directory; a second one (the return pass) is fused with the first (fg-batch)")
    s.add_argument("--out", required=True, help="output directory (an earlier `graphmap run` output is replaced)")
    s.add_argument("--overwrite", action="store_true", help=overwrite)
    s.add_argument("--method", default=DEFAULT_METHOD, choices=METHODS, help=f"default {DEFAULT_METHOD}")
    s.add_argument("--config", help="estimator options YAML (see configs/estimators.yaml)")
    _figure_workers_option(s)

    s = sub.add_parser("online", parents=[common], help="replay a run as a live stream through iSAM2 (the operator's view): "
                       "online.csv logs every incremental estimate and its latency")
    s.add_argument("run_dir")
    s.add_argument("--out", required=True, help="output directory (an earlier `graphmap online` output is replaced)")
    s.add_argument("--overwrite", action="store_true", help=overwrite)
    s.add_argument("--realtime", action="store_true", help="replay at the speed of the survey "
                   "(default: as fast as possible)")
    s.add_argument("--speed", type=_positive_float, default=1.0, metavar="X",
                   help="with --realtime: replay at X times the speed of the survey (default 1)")
    s.add_argument("--follow", action="store_true", help="follow RUN_DIR while the probe's logger writes it "
                   "(tail -f) until the logger creates RUN_DIR/END, Ctrl-C or --idle-timeout; then write the "
                   "outputs (see README, Live view)")
    s.add_argument("--idle-timeout", type=_positive_float, default=None, metavar="S",
                   help="with --follow: end the pass when no file has grown for S seconds (default: wait)")
    s.add_argument("--serve", nargs="?", const="", default=None, metavar="HOST:PORT",
                   help="serve the live view, a web page, at HOST:PORT (default 127.0.0.1:8765; "
                   "0.0.0.0:PORT to reach it from other machines)")
    s.add_argument("--linger", type=_positive_float, default=None, metavar="S",
                   help="with --serve: keep serving the final estimate S seconds after the pass "
                   "(Ctrl-C ends it sooner)")
    s.add_argument("--config", help="estimator options YAML (sections fg, online)")
    _figure_workers_option(s)

    s = sub.add_parser("compare", parents=[common], help="every method on one run: a table like thesis Table 6.2, and plots")
    s.add_argument("run_dir")
    s.add_argument("--out", required=True, help="output directory (an earlier `graphmap compare` output is replaced)")
    s.add_argument("--overwrite", action="store_true", help=overwrite)
    s.add_argument("--config", help="estimator options YAML")
    _figure_workers_option(s)

    s = sub.add_parser("batch", parents=[common], help="a survey campaign: every pass (or pair) of a directory of "
                       "run directories or a campaign file, in parallel on Dask; resumable; one summary for GIS")
    s.add_argument("campaign", help="directory of run directories, or a campaign YAML (see "
                   "configs/campaign_example.yaml)")
    s.add_argument("--out", required=True, help="output directory; an earlier `graphmap batch` output is resumed "
                   "(passes whose stamp matches are not recomputed)")
    s.add_argument("--overwrite", action="store_true", help=overwrite)
    s.add_argument("--method", default=None, choices=METHODS,
                   help=f"for the passes that do not name one (default: the campaign file's, else {DEFAULT_METHOD})")
    s.add_argument("--config", help="estimator options YAML for every pass (replaces the campaign file's config; "
                   "a pass's own overrides still apply)")
    s.add_argument("--workers", type=_positive_int, default=None, metavar="N",
                   help="worker processes of the local Dask cluster (default: one per core)")
    s.add_argument("--scheduler", metavar="ADDRESS", default=None,
                   help="an existing Dask scheduler (e.g. tcp://host:8786) instead of a local cluster")

    s = sub.add_parser("import", parents=[common], help="convert instrument logs into a run directory")
    imp = s.add_subparsers(dest="kind", required=True, metavar="KIND", parser_class=_Parser)
    i = imp.add_parser("log", parents=[common], help="a delimited IMU/odometer text log, described by a column-map spec")
    i.add_argument("input")
    i.add_argument("--spec", required=True, help="column-map spec YAML (see configs/import_spec_example.yaml)")
    i.add_argument("--out", required=True, help="run directory to write")
    i.add_argument("--overwrite", action="store_true", help="replace an existing run directory (" + overwrite + ")")
    for kind, helptext in (("rtklib-pos", "an RTKLIB .pos solution of a still occupation"),
                           ("nmea", "NMEA GGA sentences of a still occupation")):
        i = imp.add_parser(kind, parents=[common], help=helptext + "; adds/replaces a row of RUN_DIR/gnss.csv")
        i.add_argument("input")
        i.add_argument("--name", required=True, help="entry, exit, or a control point's name")
        i.add_argument("--out", required=True, help="run directory whose gnss.csv gets the row")
        i.add_argument("--t", type=float, default=None, dest="t_s",
                       help="tie the fix to this time [s] on the run clock (default: first/last still period)")
    return p


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def _guard(args, command: str, inputs):
    from graphmap.outdir import OutputGuard

    return OutputGuard(command, tuple(p for p in inputs if p is not None), getattr(args, "overwrite", False))


def _quality(est, prefix: str = "") -> bool:
    """Print the estimate's one-line verdict; True if it is FAIL."""
    from graphmap.calibration import stated_calibration_check

    q = est.quality
    _progress(prefix + (q.line() if q is not None else "quality: not assessed"))
    chk = stated_calibration_check(est.calibration)
    if chk is not None and chk.stale:  # the operator's cue to update run.yaml
        _progress(f"{prefix}{chk.summary()}; for the next pass with this wheel, run.yaml:\n{chk.run_yaml_lines}")
    return q is not None and q.verdict == "FAIL"


def _dispatch(args) -> int:
    """Run the command; its exit code (EXIT_OK, or EXIT_QUALITY_FAIL after the outputs are written)."""
    from graphmap import pipeline

    if args.command == "demo":
        pipeline.demo(args.out, progress=_progress, guard=_guard(args, "demo", ()))
    elif args.command == "simulate":
        for path in pipeline.simulate_to_dir(args.config, args.out, args.seed, args.ideal, args.overwrite,
                                             guard=_guard(args, "simulate", [args.config])):
            _progress(f"wrote {path}")
    elif args.command == "run":
        est = pipeline.run_method(args.run_dir, args.out, args.method, args.config, args.figure_workers,
                                  guard=_guard(args, "run", [*args.run_dir, args.config]))
        _progress(f"{est.method}: estimated in {est.runtime_s:.2f} s; results in {args.out}")
        return EXIT_QUALITY_FAIL if _quality(est) else EXIT_OK
    elif args.command == "online":
        return _online(args)
    elif args.command == "compare":
        comp = pipeline.compare(args.run_dir, args.out, config_path=args.config, progress=_progress,
                                figure_workers=args.figure_workers,
                                guard=_guard(args, "compare", [args.run_dir, args.config]))
        print(comp.table_markdown)
        failed = [_quality(e, f"{e.method}: ") for e in comp.estimates]
        return EXIT_QUALITY_FAIL if any(failed) else EXIT_OK
    elif args.command == "batch":
        from graphmap.campaign import run_campaign

        if not args.verbose:  # the local cluster's own INFO lines (scheduler, nannies) are noise here
            logging.getLogger("distributed").setLevel(logging.WARNING)
        res = run_campaign(args.campaign, args.out, args.method, args.config, args.workers, args.scheduler,
                           overwrite=args.overwrite, progress=not args.quiet)
        _progress(res.line())
        return EXIT_OK if res.all_passed else EXIT_QUALITY_FAIL
    elif args.command == "import":
        from graphmap import importers

        if args.kind == "log":
            report = importers.import_log(args.input, args.spec, args.out, overwrite=args.overwrite,
                                          guard=_guard(args, "import log", [args.input, args.spec]))
        else:
            if args.out == "":
                raise _usage_error("--out is empty; give the run directory whose gnss.csv gets the row")
            if args.kind == "rtklib-pos":
                report = importers.import_rtklib_pos(args.input, args.name, args.out, t_s=args.t_s)
            else:
                report = importers.import_nmea(args.input, args.name, args.out, t_s=args.t_s)
        print(report.summary() if hasattr(report, "summary") else report)
    return EXIT_OK


class _usage_error(Exception):
    """A bad argument found while running (exit 2)."""


def _online(args) -> int:
    """graphmap online: replay (default) or --follow, with the live view if --serve."""
    import threading
    import time

    from graphmap import pipeline
    from graphmap.online import format_progress

    printer = None if args.quiet else (lambda live: _progress(format_progress(live)))
    feed = server = None
    if args.serve is not None:
        from graphmap.live.feed import LiveFeed
        from graphmap.live.server import LiveServer, parse_address

        try:
            host, port = parse_address(args.serve)
        except ValueError as exc:
            raise _usage_error(str(exc)) from None
        feed = LiveFeed(os.path.basename(os.path.normpath(args.run_dir)), "follow" if args.follow else "replay")
        server = LiveServer(feed, host, port)
        try:
            url = server.start()
        except OSError as exc:
            raise _usage_error(f"--serve {host}:{port}: cannot listen there: {exc.strerror or exc}") from None
        _progress(f"live view: {url}")
    guard = _guard(args, "online", [args.run_dir, args.config])
    try:
        if args.follow:
            from graphmap.online.follow import FollowOptions

            stop = threading.Event()

            def on_sigint(signum, frame):
                if stop.is_set():  # the second Ctrl-C: stop at once, write nothing
                    _on_stop_signal(signum, frame)
                stop.set()
                _progress("Ctrl-C: the pass ends here; writing the outputs (Ctrl-C again to abort)")

            previous = None
            try:
                previous = signal.signal(signal.SIGINT, on_sigint)
            except ValueError:  # not the main thread (a library caller's): no handler
                pass
            try:
                if feed is not None:
                    feed.message(f"following {args.run_dir}")
                res = pipeline.online_follow(
                    args.run_dir, args.out, args.config, FollowOptions(idle_timeout_s=args.idle_timeout),
                    progress=printer, stop=stop, figure_workers=args.figure_workers, guard=guard,
                    on_update=None if feed is None else (lambda u: feed.publish(u.live, u.latency_s,
                                                                                u.fixes_received)))
            finally:
                if previous is not None:
                    signal.signal(signal.SIGINT, previous)
            est, ended_by = res.estimate, res.ended_by
            _progress(f"followed {args.run_dir} to its end ({ended_by})")
        else:
            def progress(live):
                if printer is not None:
                    printer(live)
                if feed is not None:
                    feed.publish(live)

            est = pipeline.online_replay(args.run_dir, args.out, args.config, args.realtime, progress=progress,
                                         figure_workers=args.figure_workers, guard=guard, speed=args.speed)
            ended_by = "end of the run"
        _progress(f"{est.method}: final estimate after {est.runtime_s:.2f} s; results in {args.out}")
        failed = _quality(est)
        if feed is not None:
            feed.finish(est, str(args.out), ended_by)
            feed.message(f"results in {args.out}")
            if args.linger:
                _progress(f"live view: serving the final estimate for {args.linger:g} s (Ctrl-C to stop)")
                try:
                    time.sleep(args.linger)
                except (Interrupted, KeyboardInterrupt):
                    pass
        return EXIT_QUALITY_FAIL if failed else EXIT_OK
    finally:
        if server is not None:
            server.stop()


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not v > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be positive")
    return v


def _check_args(parser: argparse.ArgumentParser, args) -> None:
    """Argument combinations argparse cannot check (one line and exit 2, as argparse's own)."""
    if args.command == "online":
        if args.follow and args.realtime:
            parser.error("online: --follow reads the run as the logger writes it; --realtime is for a replay")
        if args.speed != 1.0 and not args.realtime:
            parser.error("online: --speed X paces a --realtime replay")
        if args.idle_timeout is not None and not args.follow:
            parser.error("online: --idle-timeout is for --follow")
        if args.linger is not None and args.serve is None:
            parser.error("online: --linger keeps the --serve page up")
    if args.command == "batch" and args.workers is not None and args.scheduler:
        parser.error("batch: --workers is the size of the local cluster; with --scheduler the cluster's "
                     "workers are used")
    if args.command == "run":
        if len(args.run_dir) > 2:
            parser.error("run: give one run directory, or two (the A->B pass and the B->A pass back)")
        if len(args.run_dir) == 2:
            if args.method != "fg-batch":
                parser.error(f"run: two passes are fused by fg-batch only, not {args.method}")
            if os.path.realpath(args.run_dir[0]) == os.path.realpath(args.run_dir[1]):
                parser.error(f"run: {args.run_dir[0]} and {args.run_dir[1]} are the same pass; "
                             "give the A->B pass and the B->A pass back")


def _error(message) -> None:
    print(f"graphmap: error: {message}", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns the exit code (see the module docstring)."""
    from graphmap.outdir import OutputRefused

    parser = _parser()
    args = parser.parse_args(argv)
    _check_args(parser, args)
    args.verbose = getattr(args, "verbose", False)
    args.quiet = getattr(args, "quiet", False)
    level = logging.DEBUG if args.verbose else logging.WARNING if args.quiet else logging.INFO
    logging.basicConfig(level=level, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    logging.getLogger("graphmap").setLevel(level)  # also when logging was configured before (tests)
    previous = {s: signal.getsignal(s) for s in STOP_SIGNALS}
    try:
        for s in STOP_SIGNALS:
            signal.signal(s, _on_stop_signal)
    except ValueError:  # not the main thread: no handlers (a library caller's thread)
        previous = {}
    try:
        code = _dispatch(args)
    except Interrupted as exc:
        _error(f"stopped by {signal.Signals(exc.signum).name}; no output left half-written")
        return exc.exit_code
    except KeyboardInterrupt:  # a SIGINT before the handler was installed
        _error("stopped by SIGINT; no output left half-written")
        return 128 + signal.SIGINT
    except (InputError, FileExistsError, OutputRefused, _usage_error) as exc:
        _error(exc)
        return EXIT_BAD_INPUT
    except OSError as exc:  # e.g. a disk that filled up, a location that became read-only
        where = f"{exc.filename}: " if exc.filename else ""
        _error(f"{where}{exc.strerror or exc}")
        return EXIT_FAILURE
    finally:
        for s, h in previous.items():
            signal.signal(s, h if h is not None else signal.SIG_DFL)
    return code


def entry() -> None:
    """The ``graphmap`` console script: ``main()``, then exit without the interpreter's
    final cyclic garbage collection (every output is written and closed by then; the
    collection over a solved graph's objects took ~0.1 s of a 2 s ``graphmap run``)."""
    code = main()
    gc.freeze()
    sys.exit(code)


if __name__ == "__main__":
    entry()
