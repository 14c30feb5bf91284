"""`dvnfc sweep`: every scenario x configuration x seed as an independent, resumable job.

Steps: parse --seeds / --grid, resolve and validate every job's scenario (nothing runs if one is
bad), skip the jobs whose run directory already holds their finished run, run the rest on the
executor with a progress bar, then write DIR/results.csv and DIR/summary.csv and rank the
configurations. Ctrl-C or SIGTERM stops the workers, writes the CSVs of what finished and exits
130; the same command again finishes only the missing jobs. A Ctrl-C that comes when every job
has finished ends the sweep as if it had not come (its report, exit 0 or 1).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dvnfc_cli import __version__
from dvnfc_cli.errors import InputError, Interrupted, stop_signal
from dvnfc_cli.io import atomic
from dvnfc_cli.io.output_dir import claimed_output_dir
from dvnfc_cli.scenario import check_duration_option
from dvnfc_cli.signals import sigterm_as_interrupt
from dvnfc_cli.sweep.executors import Executor, make_executor
from dvnfc_cli.sweep.plan import GridAxis, SweepJob, build_jobs, parse_grid, parse_seeds
from dvnfc_cli.sweep.tables import (
    Row,
    aggregate,
    metric_columns,
    parse_rank_by,
    rank,
    write_results_csv,
    write_summary_csv,
)
from dvnfc_cli.sweep.worker import load_done

__all__ = ["SweepRequest", "default_sweep_dir", "format_report", "run_sweep"]

RESULTS_FILE = "results.csv"
SUMMARY_FILE = "summary.csv"
MANIFEST_FILE = "sweep.json"
_OUTPUTS = ((MANIFEST_FILE, "manifest"), (RESULTS_FILE, "results"), (SUMMARY_FILE, "summary"))
"""The files a sweep writes into its --out (the marker first) and what its messages call them."""


@dataclass(frozen=True)
class SweepRequest:
    scenarios: tuple[str, ...]
    out_dir: Path | None = None
    seeds: str | None = None
    """`A:B` (half-open), `N`, or a comma list of them; None: each scenario's own seed."""
    grid: tuple[str, ...] = ()
    """`key.path=v1,v2,...` per axis; the sweep runs their product."""
    overrides: tuple[str, ...] = ()
    camera: str = "rendered"
    duration_s: float | None = None
    images: str = "none"
    executor: str = "local"
    workers: int | None = None
    ray_address: str | None = None
    rank_by: str = "visibility_any"
    timeout_s: float | None = None
    top: int = 5
    progress: bool = False
    warn: Callable[[str], None] | None = None
    """Called with one line per piece of advice (`scenario_advice`) on each configuration's
    resolved scenario, once the sweep has started (its outputs checked), before any job runs."""


def default_sweep_dir() -> Path:
    return Path("runs") / f"sweep-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"


def _check_options(req: SweepRequest) -> None:
    if req.camera not in ("rendered", "geometric"):
        raise InputError(f"--camera must be rendered or geometric, not {req.camera!r}")
    if req.images not in ("png", "jpeg", "none"):
        raise InputError(f"--images must be png, jpeg or none, not {req.images!r}")
    if req.timeout_s is not None and not (math.isfinite(req.timeout_s) and req.timeout_s > 0):
        raise InputError(f"--timeout-s must be a finite number > 0, got {req.timeout_s!r}")
    check_duration_option(req.duration_s)
    if req.top < 1:
        raise InputError(f"--top must be >= 1, got {req.top}")


def _manifest(req: SweepRequest, seeds: tuple[int, ...] | None, n_jobs: int) -> dict[str, Any]:
    """sweep.json: what the sweep is; `finished` and `partial` are filled in by `_write_manifest`."""
    return {
        "dvnfc_version": __version__,
        "scenarios": list(req.scenarios),
        "seeds": None if seeds is None else list(seeds),
        "grid": list(req.grid),
        "set": list(req.overrides),
        "camera": req.camera,
        "images": req.images,
        "duration_s": req.duration_s,
        "timeout_s": req.timeout_s,
        "jobs": n_jobs,
    }


def _write_manifest(out_dir: Path, manifest: dict[str, Any], finished: int | None) -> None:
    """sweep.json with how many jobs have finished (None: the sweep is running; a sweep killed
    outright keeps that) and whether the tables are partial (true until every job finished)."""
    done = {"finished": finished, "partial": finished is None or finished < manifest["jobs"]}
    atomic.write_text(out_dir / MANIFEST_FILE, json.dumps({**manifest, **done}, indent=2) + "\n")


def _progress_bar(total: int, skipped: int, enabled: bool) -> Any:
    from tqdm import tqdm

    desc = f"sweep ({skipped} done before)" if skipped else "sweep"
    return tqdm(total=total, unit="job", desc=desc, file=sys.stderr, dynamic_ncols=True, disable=not enabled)


def run_sweep(req: SweepRequest) -> dict[str, Any]:
    """Run (or resume) a sweep; returns the report (`--json`). Bad input raises before any job runs."""
    _check_options(req)
    metric, higher = parse_rank_by(req.rank_by)
    executor = make_executor(req.executor, workers=req.workers, ray_address=req.ray_address)
    seeds = parse_seeds(req.seeds) if req.seeds is not None else None
    grid = parse_grid(req.grid, overrides=req.overrides)
    out_dir = req.out_dir if req.out_dir is not None else default_sweep_dir()
    jobs = build_jobs(
        req.scenarios,
        seeds=seeds,
        grid=grid,
        overrides=req.overrides,
        camera=req.camera,
        images=req.images,
        duration_s=req.duration_s,
        timeout_s=req.timeout_s,
        out_dir=out_dir,
    )
    with claimed_output_dir(out_dir, owned=tuple(name for name, _ in _OUTPUTS)):
        from dvnfc_cli.commands.simulate import check_output_file

        for name, what in _OUTPUTS:
            check_output_file(out_dir / name, f"sweep {what}")  # before any job runs
        manifest = _manifest(req, seeds, len(jobs))
        _write_manifest(out_dir, manifest, None)
        if req.warn is not None:  # once the sweep has started: a start-up error stays one line
            for line in advice_lines(jobs):
                req.warn(line)
        return _run_jobs(req, jobs, out_dir, executor, grid, metric, higher, manifest)


def advice_lines(jobs: Sequence[SweepJob]) -> list[str]:
    """The advice on each configuration's resolved scenario (once per configuration, the seeds
    aside), naming its file and, where the grid made it, the grid values."""
    lines: list[str] = []
    seen: set[tuple[str, str]] = set()
    for job in jobs:
        if (job.scenario, job.config) in seen:
            continue
        seen.add((job.scenario, job.config))
        source = str(job.spec.meta.get("source", job.scenario))
        where = " ".join(f"{k}={v}" for k, v in job.grid)
        for advice in job.advice:
            lines.append(advice.line(source) + (f" (--grid {where})" if where else ""))
    return lines


def _run_jobs(
    req: SweepRequest,
    jobs: list[SweepJob],
    out_dir: Path,
    executor: Executor,
    grid: tuple[GridAxis, ...],
    metric: str,
    higher: bool,
    manifest: dict[str, Any],
) -> dict[str, Any]:
    """The jobs not finished before, then the tables, the manifest's count and the report."""

    rows: dict[str, Row] = {}
    todo: list[SweepJob] = []
    for job in jobs:
        done = load_done(out_dir / job.rel_dir, job.key)
        if done is None:
            todo.append(job)
        else:
            rows[job.key] = Row(job, done["metrics"], bool(done.get("pass")), None)
    skipped = len(jobs) - len(todo)
    by_key = {j.key: j for j in todo}
    failed = 0
    stopped_by: int | None = None
    """The signal that stopped the jobs, if one did."""
    bar = _progress_bar(len(todo), skipped, req.progress)
    try:
        with sigterm_as_interrupt():
            if todo:
                with executor as ex, contextlib.closing(ex.run([j.spec for j in todo])) as results:
                    for result in results:
                        job = by_key[result.key]
                        rows[job.key] = Row(job, result.metrics, result.passed, result.error)
                        failed += result.error is not None
                        bar.update(1)
                        if failed:
                            bar.set_postfix_str(f"{failed} failed", refresh=False)
    except KeyboardInterrupt as err:
        stopped_by = stop_signal(err)
        # The workers are stopped now; a job may have finished without its result reaching us.
        for job in todo:
            if job.key not in rows and (done := load_done(out_dir / job.rel_dir, job.key)) is not None:
                rows[job.key] = Row(job, done["metrics"], bool(done.get("pass")), None)
    finally:
        bar.close()

    ordered = [rows[j.key] for j in jobs if j.key in rows]
    grid_keys = [a.key for a in grid]
    metrics = metric_columns(r.metrics for r in ordered)
    results_path = out_dir / RESULTS_FILE
    summary_path = out_dir / SUMMARY_FILE
    write_results_csv(results_path, ordered, grid_keys, metrics)
    groups = aggregate(ordered, metrics)
    write_summary_csv(summary_path, groups, grid_keys, metrics)
    _write_manifest(out_dir, manifest, len(ordered))
    report = {
        "results": str(results_path),
        "summary": str(summary_path),
        "out": str(out_dir),
        "executor": executor.describe(),
        "jobs": len(jobs),
        "skipped": skipped,
        "ran": len(ordered) - skipped,  # run by this call (not those an interruption left unrun)
        "failed": failed,
        "passed": sum(r.passed for r in ordered),
        "rank_by": metric,
        "higher_is_better": higher,
        "best": rank(groups, metric, higher, top=req.top),
        "finished": len(ordered),
        "partial": len(ordered) < len(jobs),
    }
    if stopped_by is not None and len(ordered) < len(jobs):  # Ctrl-C after the last job: the sweep is whole
        stop = Interrupted.with_finished(
            "sweep", f"{len(ordered)} of {len(jobs)} jobs", results_path, stopped_by
        )
        stop.partial_summary = report  # --json prints it before the exit 130 (143)
        raise stop
    return report


def _shown(value: Any) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):  # as the CSVs and YAML write it
        return str(value).lower()
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def format_report(report: dict[str, Any]) -> str:
    """The human report: counts, the two CSVs, and the best configurations per scenario."""
    lines = [
        f"sweep {report['out']}: {report['jobs']} job{'' if report['jobs'] == 1 else 's'} "
        f"({report['skipped']} already done, "
        f"{report['ran']} run on {report['executor']}, {report['failed']} failed), "
        f"{report['passed']} passed their expectations",
        f"  results  {report['results']}",
        f"  summary  {report['summary']}",
    ]
    sign = "higher" if report["higher_is_better"] else "lower"
    lines.append(f"best configurations by {report['rank_by']} (mean over seeds, {sign} is better):")
    scenario = None
    for b in report["best"]:
        if b["scenario"] != scenario:
            scenario = b["scenario"]
            lines.append(f"  {scenario}")
        grid = " ".join(f"{k}={_shown(v)}" for k, v in b["grid"].items()) or "(no grid)"
        spread = f" ± {_shown(b['std'])}" if b["std"] is not None else ""
        lines.append(
            f"    {b['rank']}. {grid}  {b['metric']} {_shown(b['value'])}{spread}  "
            f"pass {b['pass_rate']:.0%} of {b['runs']}"
            + (f", {b['failed']} failed" if b["failed"] else "")
            + f"  [{b['config']}]"
        )
    return "\n".join(lines)
