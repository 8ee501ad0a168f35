"""Survey campaigns: many passes in parallel on Dask (``graphmap batch``).

A campaign is a directory of run directories or a campaign file
(``graphmap.campaign.spec``; ``configs/campaign_example.yaml``). Each pass, or pair of
passes fused two-way, is one task (``graphmap.campaign.task``), run on a
``dask.distributed`` worker through ``graphmap.pipeline.run_method``, the library
function of ``graphmap run``; workers get paths and return scalars. Without a scheduler
address a ``LocalCluster`` of worker processes is started (one per core).

Output directory ``OUT``::

    OUT/.graphmap-output.json   manifest, command "batch" (the summary, configs/)
    OUT/campaign.csv|.geojson|.gpkg|.html   the summary (graphmap.campaign.summary)
    OUT/passes/<name>/          a `graphmap run` output + .graphmap-stamp.json, each
                                written atomically by its worker
    OUT/configs/<name>.yaml     the estimator config of a pass with overrides

The ``--out`` rule is that of every command (``graphmap.outdir``): nothing graphmap did
not write is ever deleted. An earlier campaign output in OUT is resumed: passes whose
stamp (inputs, resolved config, graphmap version) matches are not recomputed. Anything
else that exists needs ``overwrite`` and is replaced. Temporary directories of tasks
stopped by a killed worker or client (``passes/.NAME.tmp-*``, ``passes/.NAME.old-*``,
made by ``graphmap.io.atomic_directory``) are removed when the campaign finishes or
is run again.
"""

from __future__ import annotations

import logging
import os
import re
import shutil
import sys
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import yaml

from graphmap.campaign.spec import Campaign, PassSpec, load_campaign, merged_config
from graphmap.campaign.summary import SUMMARY_FILES, write_summary
from graphmap.campaign.task import DONE, FAILED, REUSED, PassResult, PassTask, run_pass

__all__ = ["Campaign", "CampaignResult", "PassResult", "PassSpec", "PassTask", "load_campaign", "run_campaign",
           "run_pass", "DONE", "FAILED", "REUSED"]

log = logging.getLogger(__name__)

COMMAND = "batch"
PASSES_DIR = "passes"
CONFIGS_DIR = "configs"
_STAGING = re.compile(r"^\.(?P<name>.+)\.(tmp|old)-[A-Za-z0-9_]+$")  # graphmap.io.atomic_directory's


@dataclass(frozen=True)
class CampaignResult:
    out: Path
    results: tuple[PassResult, ...]  # by pass name
    wall_s: float  # the whole campaign, cluster start included
    cluster_start_s: float  # starting the local cluster (or connecting to the scheduler)
    workers: int
    worker_peak_rss_mb: dict  # worker address -> peak resident memory [MiB] at the end

    def count(self, status: str) -> int:
        return sum(r.status == status for r in self.results)

    @property
    def failed_verdicts(self) -> int:
        return sum(r.verdict == "FAIL" for r in self.results)

    @property
    def all_passed(self) -> bool:
        """No pass failed and no verdict is FAIL (the command's exit code 0)."""
        return self.count(FAILED) == 0 and self.failed_verdicts == 0

    def line(self) -> str:
        v = {k: sum(r.verdict == k for r in self.results) for k in ("PASS", "WARN", "FAIL")}
        return (f"batch: {len(self.results)} passes: {self.count(DONE)} done, {self.count(REUSED)} reused, "
                f"{self.count(FAILED)} failed; verdicts " + ", ".join(f"{k} {n}" for k, n in v.items())
                + f"; {self.wall_s:.1f} s on {self.workers} worker(s); summary in {self.out / 'campaign.html'}")


# --- the output directory -------------------------------------------------------------
def _tidy(out: Path) -> None:
    """Remove what tasks stopped half-way left in OUT/passes (their atomic_directory
    temporaries), and passes/ itself if that leaves it empty. Only in a campaign's own
    output (its manifest), only graphmap's temporary-directory names."""
    d = out / PASSES_DIR
    if not d.is_dir() or d.is_symlink():
        return
    for entry in os.scandir(d):
        if _STAGING.match(entry.name) and entry.is_dir(follow_symlinks=False):
            log.debug("removing %s (left by a stopped task)", entry.path)
            shutil.rmtree(entry.path, ignore_errors=True)
    if not any(os.scandir(d)):
        d.rmdir()


def _prepare(out: Path, campaign: Campaign, overwrite: bool) -> list[str]:
    """Apply the --out rule; make OUT; return the files its manifest lists so far."""
    from graphmap.outdir import OutputGuard, read_manifest

    manifest = read_manifest(out) if out.is_dir() and not out.is_symlink() else None
    if manifest is not None and manifest.get("command") == COMMAND:
        _tidy(out)
    guard = OutputGuard(COMMAND, tuple(campaign.inputs), overwrite)
    guard.check(out)  # raises OutputRefused: exit 2
    listed: list[str] = []
    if out.is_dir():
        if manifest is not None and manifest.get("command") == COMMAND:
            listed = list(manifest["files"])  # resumed
        else:  # --overwrite, and the guard found nothing in it that graphmap did not write
            shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    return listed


def _write_manifest(out: Path, files: list[str]) -> None:
    from graphmap.outdir import write_manifest

    # every top-level file graphmap writes here (passes/<name>/ have their own manifests); a
    # listed file that is not (yet) there is harmless, a written one not listed would be foreign
    write_manifest(out, COMMAND, sorted(set(files)))


def _tasks(out: Path, campaign: Campaign) -> tuple[list[PassTask], list[str]]:
    tasks, configs = [], []
    for p in campaign.passes:
        config = p.config_path
        if p.overrides:
            rel = f"{CONFIGS_DIR}/{p.name}.yaml"
            configs.append(rel)
            config = str((out / rel).resolve())
        tasks.append(PassTask(p.name, p.run_dirs, str((out / PASSES_DIR / p.name).resolve()), p.method, config))
    return tasks, configs


def _write_configs(out: Path, campaign: Campaign) -> None:
    from graphmap.io import atomic_write_text

    for p in campaign.passes:
        if p.overrides:
            (out / CONFIGS_DIR).mkdir(exist_ok=True)
            text = (f"# estimator config of pass {p.name}: {p.config_path or 'the defaults'} with the campaign "
                    f"file's overrides (line {p.line})\n" + yaml.safe_dump(merged_config(p.config_path, p.overrides),
                                                                           sort_keys=False))
            path = out / CONFIGS_DIR / f"{p.name}.yaml"
            if not path.exists() or path.read_text(encoding="utf-8") != text:  # same text: the stamp is unchanged
                atomic_write_text(path, text)
                path.chmod(0o644)


def _input_size(task: PassTask) -> int:
    """Bytes of IMU data: tasks are submitted longest first, so no long pass starts last."""
    try:
        return sum(os.stat(Path(d) / "imu.csv").st_size for d in task.run_dirs)
    except OSError:
        return 0


def _peak_rss_mb() -> float:
    import resource

    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux, bytes on macOS
    return rss / (1024 * 1024) if sys.platform == "darwin" else rss / 1024


# --- the engine ---------------------------------------------------------------------------
def _client(workers: int | None, scheduler: str | None):
    """(client, cluster or None, workers)."""
    from distributed import Client, LocalCluster

    if scheduler:
        client = Client(scheduler)
        n = len(client.scheduler_info(n_workers=-1)["workers"]) if _takes_n_workers(client) else \
            len(client.scheduler_info()["workers"])
        return client, None, n
    n = workers or os.cpu_count() or 1
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, dashboard_address=None)
    return Client(cluster), cluster, n


def _takes_n_workers(client) -> bool:
    import inspect

    return "n_workers" in inspect.signature(client.scheduler_info).parameters


def run_campaign(source: str | Path, out: str | Path, method: str | None = None,
                 config_path: str | Path | None = None, workers: int | None = None,
                 scheduler: str | None = None, *, overwrite: bool = False, progress: bool = True
                 ) -> CampaignResult:
    """graphmap batch: every pass of the campaign at ``source`` on Dask, outputs in ``out``.

    ``workers``: processes of the local cluster (default one per core); ``scheduler``: the
    address of an existing one (``tcp://host:8786``) instead. ``progress``: a progress bar
    on stderr (done / failed / remaining, time left). Raises InputError (bad campaign),
    OutputRefused (the --out rule); a pass's own failure is in its PassResult."""
    from distributed import as_completed
    from tqdm import tqdm
    from tqdm.contrib.logging import logging_redirect_tqdm

    t0 = time.perf_counter()
    campaign = load_campaign(source, method, config_path)
    out = Path(out)
    listed = _prepare(out, campaign, overwrite)
    tasks, configs = _tasks(out, campaign)
    _write_manifest(out, listed + configs + list(SUMMARY_FILES))  # before the files: none is ever foreign
    _write_configs(out, campaign)
    by_name = {t.name: t for t in tasks}
    results: dict[str, PassResult] = {}
    token = uuid.uuid4().hex[:8]
    client, cluster, n_workers = _client(workers, scheduler)
    t_cluster = time.perf_counter() - t0
    try:
        futures = {client.submit(run_pass, t, key=f"graphmap-pass-{t.name}-{token}", pure=False): t.name
                   for t in sorted(tasks, key=_input_size, reverse=True)}
        bar = tqdm(total=len(tasks), unit="pass", disable=not progress, file=sys.stderr, dynamic_ncols=True,
                   smoothing=0.1)
        with bar, logging_redirect_tqdm(loggers=[logging.getLogger("graphmap"), logging.getLogger("distributed")]):
            for fut in as_completed(futures):
                name = futures[fut]
                if fut.status == "finished":
                    r = fut.result()
                else:  # the task itself never raises: its worker died (too often), or it was cancelled
                    exc = fut.exception() if fut.status == "error" else None
                    t = by_name[name]
                    msg = f"{type(exc).__name__}: {exc}" if exc is not None else f"task {fut.status}"
                    r = PassResult(t.name, t.run_dirs, t.method, FAILED, t.out_dir, error=" ".join(msg.split()))
                fut.release()
                results[name] = r
                for w in r.warnings:
                    log.warning("%s: %s", name, w)
                if r.status == FAILED:
                    log.warning("%s: failed: %s", name, r.error)
                elif r.verdict == "FAIL":
                    log.warning("%s: quality FAIL: %s", name, "; ".join(r.reasons[:2]))
                nf = sum(x.status == FAILED for x in results.values())
                bar.set_postfix_str(f"done {len(results) - nf}, failed {nf}, remaining {len(tasks) - len(results)}",
                                    refresh=False)
                bar.update(1)
        try:
            rss = client.run(_peak_rss_mb)
        except Exception:  # a worker gone at the end: memory is a report, not a result
            rss = {}
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    _tidy(out)
    ordered = tuple(results[t.name] for t in tasks)
    written = write_summary(out, ordered, f"graphmap campaign {Path(campaign.source).name}")
    _write_manifest(out, listed + configs + written)
    res = CampaignResult(out, tuple(sorted(ordered, key=lambda r: r.name)), time.perf_counter() - t0, t_cluster,
                         n_workers, rss)
    log.info("%s", res.line())
    return res
