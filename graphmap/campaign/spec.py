"""What a campaign is: its passes, read from a directory of run directories or a
campaign file (``configs/campaign_example.yaml`` explains every key).

Every pass becomes a :class:`PassSpec` (absolute paths only: a worker on another
machine reads the same paths). Errors in the campaign file are ``InputError`` naming
its line; a run directory that is missing or broken is not an error here but a failed
pass, found by the worker (the others go on).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from graphmap.errors import InputError
from graphmap.yamlconf import Items, Section, read_yaml, read_yaml_file

CAMPAIGN_FORMAT = "graphmap-campaign/1"
RUN_YAML = "run.yaml"
CONFIG_SECTIONS = ("fg", "online", "ekf")  # the sections of an estimator config (graphmap.pipeline)
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._+-]*$")


@dataclass(frozen=True)
class PassSpec:
    """One task: a pass (one run directory) or a pair (A->B and B->A, fused two-way)."""

    name: str  # unique in the campaign; the output goes to OUT/passes/<name>
    run_dirs: tuple[str, ...]  # absolute
    method: str
    config_path: str | None  # the campaign's estimator config (absolute), None: defaults
    overrides: dict = field(default_factory=dict, compare=False)  # merged over it for this pass
    line: int | None = None  # where the campaign file lists it


@dataclass(frozen=True)
class Campaign:
    source: str  # the campaign file or directory
    passes: tuple[PassSpec, ...]

    @property
    def inputs(self) -> list[str]:
        """Every path the campaign reads (for the --out rule)."""
        out = [self.source] + [d for p in self.passes for d in p.run_dirs]
        return out + sorted({p.config_path for p in self.passes if p.config_path})


def _abs(p: str | Path, base: Path) -> str:
    p = Path(p).expanduser()
    return str((p if p.is_absolute() else base / p).resolve())


def load_campaign(source: str | Path, method: str | None = None, config_path: str | Path | None = None
                  ) -> Campaign:
    """The campaign at ``source``: a directory whose subdirectories holding a run.yaml are
    the passes (one pass each, sorted by name), or a campaign YAML file. ``method`` and
    ``config_path`` (the command line's --method/--config) replace the file's top-level
    ``method``/``config``; a pass's own ``method``/``config`` keys still apply over them."""
    from graphmap.pipeline import DEFAULT_METHOD, METHODS

    src = Path(source)
    if method is not None and method not in METHODS:
        raise InputError(None, None, f"unknown method {method!r}; choose from {', '.join(METHODS)}")
    cli_config = None if config_path is None else _abs(config_path, Path.cwd())
    if src.is_dir():
        if (src / RUN_YAML).exists():
            raise InputError(src, None, "is a run directory, not a campaign; use `graphmap run`, or give the "
                             "directory holding the run directories")
        dirs = sorted(d for d in src.iterdir() if d.is_dir() and (d / RUN_YAML).is_file())
        if not dirs:
            raise InputError(src, None, "no run directories in it (subdirectories holding a run.yaml)")
        passes = tuple(PassSpec(d.name, (str(d.resolve()),), method or DEFAULT_METHOD, cli_config) for d in dirs)
        _check_config(cli_config)
        return Campaign(str(src.resolve()), passes)
    if not src.exists():
        raise InputError(src, None, "campaign does not exist (give a directory of run directories or a "
                         "campaign YAML file)")
    return _from_file(src, read_yaml_file(src), method, cli_config)


def load_campaign_text(text: str, path: str | Path, method: str | None = None,
                       config_path: str | Path | None = None) -> Campaign:
    """A campaign file's text (relative paths against ``path``'s directory)."""
    return _from_file(Path(path), read_yaml(text, path), method,
                      None if config_path is None else _abs(config_path, Path.cwd()))


def _check_config(path: str | None) -> None:
    if path is not None:
        from graphmap.pipeline import load_estimator_config

        load_estimator_config(path)  # bad options are the campaign's error (exit 2), not every pass's


def _from_file(src: Path, root: Section, method: str | None, cli_config: str | None) -> Campaign:
    from graphmap.pipeline import DEFAULT_METHOD, METHODS

    fmt = root.take("format", kind=str)
    if fmt != CAMPAIGN_FORMAT:
        raise root.error("format", f"expected {CAMPAIGN_FORMAT!r}, got {fmt!r}")
    here = src.resolve().parent
    root.take("name", None, kind=str)  # for people; the summary uses the file name
    base = Path(_abs(root.take("root", ".", kind=str), here))
    top_method = root.take("method", None, kind=str)
    if top_method is not None and top_method not in METHODS:
        raise root.error("method", f"unknown method {top_method!r}; choose from {', '.join(METHODS)}")
    top_config = root.take("config", None, kind=str)
    default_method = method or top_method or DEFAULT_METHOD
    config = cli_config or (None if top_config is None else _abs(top_config, here))
    if config is not None and not Path(config).is_file():
        raise (root.error("config", f"estimator config {config} does not exist") if cli_config is None
               else InputError(config, None, "estimator config does not exist"))
    _check_config(config)
    if "passes" not in root.values:
        raise root.error(None, "missing required key 'passes'")
    items, items_line = root.values.pop("passes"), root.lines["passes"]
    if not isinstance(items, Items) or not items.values:
        raise InputError(str(src), items_line, "passes: expected a non-empty list")
    root.finish()
    passes: list[PassSpec] = []
    seen: dict[str, int] = {}
    for i, (item, line) in enumerate(zip(items.values, items.lines)):
        where = f"passes[{i}]"
        if isinstance(item, str):
            item = Section(str(src), where, line, {"run": item}, {"run": line})
        if not isinstance(item, Section):
            raise InputError(str(src), line, f"{where}: expected a run directory or a mapping, got {item!r}")
        item.where = where
        run = item.take("run", None, kind=str)
        pair = item.take("pair", None, kind=list)
        if (run is None) == (pair is None):
            raise item.error(None, "give either 'run' (one pass) or 'pair' (the A->B and B->A passes of one duct)")
        if pair is not None and (len(pair) != 2 or not all(isinstance(p, str) for p in pair)):
            raise item.error("pair", f"expected two run directories, got {pair!r}")
        run_dirs = tuple(_abs(p, base) for p in ([run] if run is not None else pair))
        if len(run_dirs) == 2 and run_dirs[0] == run_dirs[1]:
            raise item.error("pair", f"{pair[0]} and {pair[1]} are the same pass")
        name = item.take("name", None, kind=str) or Path(run_dirs[0]).name
        if not _NAME.match(name):
            raise item.error("name" if item.has("name") else None,
                             f"pass name {name!r}: letters, digits and . _ + - only (it names a directory)")
        if name in seen:
            raise item.error("name" if "name" in item.lines else None,
                             f"pass name {name!r} is used twice (also line {seen[name]}); give each a 'name'")
        seen[name] = line
        m = item.take("method", None, kind=str) or default_method
        if m not in METHODS:
            raise item.error("method", f"unknown method {m!r}; choose from {', '.join(METHODS)}")
        if len(run_dirs) == 2 and m != "fg-batch":
            raise item.error("method" if "method" in item.lines else None,
                             f"a pair is fused by fg-batch only, not {m!r}")
        overrides = {}
        cfg = item.section("config", required=False)
        if cfg is not None:
            overrides = cfg.plain()
            _check_overrides(overrides, config, str(src), item.lines["config"], where)
        item.finish()
        passes.append(PassSpec(name, run_dirs, m, config, overrides, line))
    return Campaign(str(src.resolve()), tuple(passes))


def merged_config(base_path: str | None, overrides: dict) -> dict:
    """The estimator config of a pass: the campaign's file with the pass's overrides
    merged over it, section by section and key by key."""
    base = read_yaml_file(base_path).plain() if base_path else {}
    out = {k: dict(v) if isinstance(v, dict) else v for k, v in base.items()}
    for section, values in overrides.items():
        out[section] = {**(out.get(section) or {}), **values}
    return out


def _check_overrides(overrides: dict[str, Any], base: str | None, path: str, line: int, where: str) -> None:
    from graphmap.ekf.options import EkfOptions
    from graphmap.graph.options import GraphOptions
    from graphmap.online.options import OnlineOptions

    for section, values in overrides.items():
        if section not in CONFIG_SECTIONS:
            raise InputError(path, line, f"{where}.config: unknown section {section!r} "
                             f"(known: {', '.join(CONFIG_SECTIONS)})")
        if not isinstance(values, dict):
            raise InputError(path, line, f"{where}.config.{section}: expected a mapping of options")
    merged = merged_config(base, overrides)
    try:
        GraphOptions.from_dict(merged.get("fg"), path)
        OnlineOptions.from_dict(merged.get("online"), path)
        EkfOptions.from_dict(merged.get("ekf"), path)
    except InputError as exc:
        raise InputError(path, line, f"{where}.config: {exc.message}") from None
