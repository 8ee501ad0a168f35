"""Output directories: graphmap never destroys what it did not write.

Every directory a command writes gets a manifest, ``.graphmap-output.json``
(``MANIFEST``): the command, graphmap's version and every file written (paths
relative to the directory). It is written last, inside the temporary directory, so
a directory that has one is complete.

The rule for ``--out`` (``OutputGuard.check``, the same for every command that writes):

* ``--out ""`` is an error.
* Never replaced, not even with ``--overwrite``: a filesystem root, the home
  directory, the current directory, any directory holding one of them, a directory
  that is or holds an input of the command (a run directory, ``--config``, a spec,
  the log), a file or symbolic link, and a directory holding anything graphmap did
  not write (a file not in its manifest; a directory without a manifest that is not
  empty).
* An existing complete earlier output of the same command (manifest of that command,
  nothing added) is replaced without asking — for the commands that write results
  (``run``, ``online``, ``compare``, ``demo``). Commands that write a run directory
  (``simulate``, ``import log``: input data for the next step) always need
  ``--overwrite`` to replace one.
* Anything else that exists (an empty directory, another command's output) needs
  ``--overwrite``.
* The location must be writable; that is tried before the estimate.

The check runs twice: before any work (the CLI exits 2 at once) and again just
before the finished directory is renamed into place (files added meanwhile still
count). The library functions (``graphmap.pipeline``) replace their output as
before when they are given no guard.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

from graphmap.io import atomic_directory

log = logging.getLogger(__name__)

MANIFEST = ".graphmap-output.json"
MANIFEST_FORMAT = "graphmap-output/1"
# commands whose earlier output is input data (a run directory): replaced only with --overwrite
RUN_DIRECTORY_COMMANDS = ("simulate", "import log")


class OutputRefused(Exception):
    """An ``--out`` the output rule refuses (the command line exits 2 with its message)."""


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("graphmap")
    except Exception:  # not installed (run from a source tree)
        from graphmap import __version__

        return __version__


# --- the manifest ------------------------------------------------------------------
def files_below(d: Path) -> list[str]:
    """Every file (and symbolic link) below ``d``, as sorted POSIX paths relative to it,
    the manifest itself excluded."""
    out = []
    for root, dirs, files in os.walk(d):
        rel = Path(root).relative_to(d)
        out += [(rel / f).as_posix() for f in files]
        out += [(rel / x).as_posix() for x in dirs if (Path(root) / x).is_symlink()]
    return sorted(f for f in out if f != MANIFEST)


def foreign_files(d: str | Path) -> list[str]:
    """What below ``d`` graphmap did not write: files no manifest lists (``d``'s own, or
    that of the subdirectory holding them, e.g. demo's run/ and results/) and empty
    directories no manifest accounts for; relative POSIX paths, sorted."""
    d = Path(d)
    manifest = read_manifest(d)
    listed = set(manifest["files"]) if manifest else set()
    out = []
    for entry in sorted(os.scandir(d), key=lambda e: e.name):
        name = entry.name
        if entry.is_dir(follow_symlinks=False):
            inner = [f"{name}/{f}" for f in foreign_files(entry.path)]
            out += [f for f in inner if f not in listed]
            if not any(os.scandir(entry.path)) and not any(f.startswith(name + "/") for f in listed):
                out.append(name + "/")  # an empty directory of the user's
        elif name not in listed and not (name == MANIFEST and manifest is not None):
            out.append(name)
    return out


def write_manifest(d: str | Path, command: str, files: Iterable[str] | None = None) -> Path:
    """Write ``d/MANIFEST`` listing ``files`` (default: everything below ``d``)."""
    d = Path(d)
    doc = {"format": MANIFEST_FORMAT, "command": command, "graphmap_version": _version(),
           "files": sorted(files_below(d) if files is None else files)}
    p = d / MANIFEST
    p.write_text(json.dumps(doc, indent=1) + "\n", encoding="utf-8")
    p.chmod(0o644)
    return p


def read_manifest(d: str | Path) -> dict | None:
    """The manifest of ``d``, or None if it has none (or an unreadable one)."""
    p = Path(d) / MANIFEST
    try:
        doc = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(doc, dict) or doc.get("format") != MANIFEST_FORMAT or not isinstance(doc.get("files"), list):
        return None
    return doc


def record_written(d: str | Path, name: str) -> None:
    """Add ``name`` (a file graphmap just wrote into ``d``, e.g. an imported gnss.csv) to
    ``d``'s manifest, if it has one: the file is graphmap's, not the user's."""
    doc = read_manifest(d)
    if doc is not None and name not in doc["files"]:
        write_manifest(d, doc["command"], doc["files"] + [name])


# --- the rule ------------------------------------------------------------------------
def _resolve(p: str | Path) -> Path:
    return Path(os.path.realpath(os.path.abspath(os.path.expanduser(str(p)))))


def _holds(outer: Path, inner: Path) -> bool:
    """``outer`` is ``inner`` or one of its ancestors (both resolved)."""
    return outer == inner or outer in inner.parents


def _probe_writable(out: Path) -> None:
    """Create and remove a directory where ``out`` will be made: a read-only location is
    reported now, not after the estimate."""
    parent = out.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise OutputRefused(f"{out}: {parent} is not a directory")
    probe = parent / f".graphmap-probe-{os.getpid()}"
    try:
        os.mkdir(probe)
        os.rmdir(probe)
    except OSError as exc:
        raise OutputRefused(f"{out}: cannot write in {parent} ({exc.strerror or exc})") from None


@dataclass(frozen=True)
class OutputGuard:
    """The output rule of one command (see the module docstring).

    ``command``: e.g. ``"run"``, ``"import log"``; ``inputs``: the paths the command
    reads (None entries are skipped); ``overwrite``: ``--overwrite`` was given."""

    command: str
    inputs: tuple = ()
    overwrite: bool = False

    def check(self, out: str | Path) -> Path:
        """Raise OutputRefused unless ``out`` may be written; return it as a Path."""
        if str(out) == "":
            raise OutputRefused("--out is empty; give the output directory")
        shown = str(out)
        target = _resolve(out)
        home = _resolve(Path.home())
        if target.parent == target:
            raise OutputRefused(f"{shown}: refusing to write over a filesystem root; choose a new directory")
        if _holds(target, home):
            raise OutputRefused(f"{shown}: refusing to replace the home directory or a directory holding it; "
                                "choose a new directory")
        if _holds(target, _resolve(os.getcwd())):
            raise OutputRefused(f"{shown}: refusing to replace the current directory or a directory holding it; "
                                "choose a new directory")
        for p in self.inputs:
            if p is not None and _holds(target, _resolve(p)):
                raise OutputRefused(f"{shown}: refusing to replace a directory that is or holds the input {p}; "
                                    "choose another output directory")
        if not os.path.lexists(out):
            _probe_writable(target)
            return Path(out)
        if os.path.islink(out) or not os.path.isdir(out):
            raise OutputRefused(f"{shown} exists and is not a directory; not replacing it")
        manifest = read_manifest(out)
        foreign = foreign_files(out)
        if foreign:
            what = "is an earlier graphmap output but holds" if manifest else "holds"
            raise OutputRefused(f"{shown} {what} files graphmap did not write (e.g. {foreign[0]}); graphmap "
                                "never replaces such a directory, not even with --overwrite: move them out "
                                "or choose a new directory")
        own = (manifest is not None and manifest.get("command") == self.command
               and self.command not in RUN_DIRECTORY_COMMANDS)
        if not own and not self.overwrite:
            what = ("no graphmap manifest" if manifest is None else
                    f"the output of `graphmap {manifest.get('command')}`")
            raise OutputRefused(f"{shown} already exists ({what}); give --overwrite to replace it, "
                                "or choose another directory")
        _probe_writable(target)
        return Path(out)


# --- writing ----------------------------------------------------------------------------
class _DropStagingPath(logging.Filter):
    """Drop log records that name a staging directory: the deliverables' own "wrote N
    files to .OUT.tmp-XXXX" line, which ``output_directory`` replaces by one naming OUT
    and counting every file."""

    def __init__(self, staging: Path):
        super().__init__()
        self.staging = staging.name

    def filter(self, record: logging.LogRecord) -> bool:
        return self.staging not in record.getMessage()


def _make_readable(d: Path) -> None:
    """Outputs are meant to be shared: rw-r--r-- files in rwxr-xr-x directories (temporary
    files are created private)."""
    for root, dirs, files in os.walk(d):
        for x in dirs:
            if not os.path.islink(os.path.join(root, x)):
                os.chmod(os.path.join(root, x), 0o755)
        for f in files:
            if not os.path.islink(os.path.join(root, f)):
                os.chmod(os.path.join(root, f), 0o644)


@contextlib.contextmanager
def output_directory(out: str | Path, command: str, guard: OutputGuard | None = None) -> Iterator[Path]:
    """``graphmap.io.atomic_directory`` for a command's output: yields the temporary
    directory; when the block succeeds, writes the manifest into it, checks ``guard``
    again (if given) and renames it to ``out``; logs "COMMAND: wrote N files to OUT"."""
    out = Path(out)
    if guard is not None:
        guard.check(out)
    outputs_log = logging.getLogger("graphmap.outputs")
    with atomic_directory(out, overwrite=True, before_replace=guard.check if guard else None) as tmp:
        quiet = _DropStagingPath(tmp)
        outputs_log.addFilter(quiet)
        try:
            yield tmp
        finally:
            outputs_log.removeFilter(quiet)
        _make_readable(tmp)
        n = len(files_below(tmp))
        write_manifest(tmp, command)
    log.info("%s: wrote %d files to %s", command, n, out)
