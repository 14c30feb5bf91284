"""The sweep's tables: results.csv (one row per run), summary.csv (per scenario and configuration)
and the ranking of configurations by one metric.

results.csv columns (SPEC "Commands"): `scenario`, `seed`, one column per `--grid` key named by
its key path, every metric name of summary.json (`METRIC_NAMES` order, then any other metric the
runs report), `pass`; then dvnfc's own: `error` (why a job failed; empty when it ran), `config`
(the configuration hash) and `run_dir` (relative to the sweep directory). Floats are written with
`repr` (they read back bit for bit), null as an empty cell, booleans as `true` / `false`.

summary.csv: `scenario`, `config`, the grid keys, `runs`, `failed` (jobs that raised or timed
out), `pass_rate` (passed / runs, a failed job counting as not passed), then `<metric>_mean`,
`_std` (population), `_min`, `_max` per metric over the runs that reported a value (a null,
such as `settling_time_s` of a run that never settled, is left out), and `_n`, how many did.

Ranking sign: higher is better for `visibility_*`, `gt_visibility_*`, `min_*` (separation and
clearance margins), `detections`, `realtime_factor` and `pass_rate`; lower is better for every
other metric (errors, RMSEs, settling time, collisions, false detections, path length, jerk,
step times). `METRIC:max` / `METRIC:min` states the direction explicitly.
"""

from __future__ import annotations

import csv
import difflib
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dvnfc_cli.errors import InputError
from dvnfc_cli.io.atomic import replacing
from dvnfc_cli.scenario import METRIC_NAMES
from dvnfc_cli.sweep.plan import SweepJob, format_value

__all__ = [
    "STAT_NAMES",
    "TIMING_METRICS",
    "ConfigStats",
    "Row",
    "aggregate",
    "higher_is_better",
    "metric_columns",
    "parse_rank_by",
    "rank",
    "results_header",
    "summary_header",
    "write_results_csv",
    "write_summary_csv",
]

TIMING_METRICS: tuple[str, ...] = ("realtime_factor", "controller_step_ms_p50", "controller_step_ms_p99")
"""Metrics that measure the machine, not the run: they differ between two runs of the same job."""
STAT_NAMES: tuple[str, ...] = ("mean", "std", "min", "max")
_HIGHER_PREFIXES = ("visibility_", "gt_visibility_", "min_")
_HIGHER_NAMES = frozenset({"detections", "realtime_factor", "pass_rate"})


@dataclass(frozen=True)
class Row:
    """One job's outcome: metrics of its summary.json (None when it failed), pass, error."""

    job: SweepJob
    metrics: dict[str, Any] | None
    passed: bool
    error: str | None


@dataclass(frozen=True)
class ConfigStats:
    scenario: str
    config: str
    config_index: int
    grid: tuple[tuple[str, Any], ...]
    runs: int
    failed: int
    passed: int
    stats: dict[str, tuple[float, float, float, float] | None]
    """metric -> (mean, std, min, max) over the runs with a value, or None when no run has one."""
    counts: dict[str, int] = field(default_factory=dict)
    """metric -> how many runs reported a value (the `n` behind `stats`)."""

    @property
    def pass_rate(self) -> float:
        return self.passed / self.runs if self.runs else 0.0


def higher_is_better(metric: str) -> bool:
    """The ranking sign of a metric (see the module docstring)."""
    return metric in _HIGHER_NAMES or metric.startswith(_HIGHER_PREFIXES)


def parse_rank_by(text: str) -> tuple[str, bool]:
    """`"visibility_any"` -> ("visibility_any", True); `"human_rmse_m:max"` -> ("human_rmse_m", True)."""
    metric, sep, direction = text.strip().partition(":")
    known = (*METRIC_NAMES, "pass_rate")
    if metric not in known:
        close = difflib.get_close_matches(metric, known, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(known)})"
        raise InputError(f"--rank-by: unknown metric {metric!r}{hint}")
    if not sep:
        return metric, higher_is_better(metric)
    if direction not in ("max", "min"):
        raise InputError(f"--rank-by {text!r}: the direction after ':' must be max or min")
    return metric, direction == "max"


def metric_columns(metric_dicts: Iterable[dict[str, Any] | None]) -> list[str]:
    """METRIC_NAMES, then any other metric name the runs reported, sorted."""
    extra: set[str] = set()
    for m in metric_dicts:
        if m:
            extra.update(k for k in m if k not in METRIC_NAMES)
    return [*METRIC_NAMES, *sorted(extra)]


def results_header(grid_keys: Sequence[str], metrics: Sequence[str]) -> list[str]:
    return ["scenario", "seed", *grid_keys, *metrics, "pass", "error", "config", "run_dir"]


def summary_header(grid_keys: Sequence[str], metrics: Sequence[str]) -> list[str]:
    stats = [f"{m}_{s}" for m in metrics for s in (*STAT_NAMES, "n")]
    return ["scenario", "config", *grid_keys, "runs", "failed", "pass_rate", *stats]


def _write_csv(path: Path, header: Sequence[str], rows: Iterable[Sequence[str]]) -> None:
    with replacing(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f, lineterminator="\n")
        writer.writerow(header)
        writer.writerows(rows)


def write_results_csv(
    path: Path, rows: Sequence[Row], grid_keys: Sequence[str], metrics: Sequence[str]
) -> None:
    """results.csv, rows in the order given (the sweep's: scenario, configuration, seed)."""

    def cells(row: Row) -> list[str]:
        values = row.metrics or {}
        return [
            row.job.scenario,
            str(row.job.seed),
            *(format_value(v) for _, v in row.job.grid),
            *(format_value(values.get(m)) for m in metrics),
            format_value(row.passed),
            row.error or "",
            row.job.config,
            row.job.rel_dir,
        ]

    _write_csv(path, results_header(grid_keys, metrics), (cells(r) for r in rows))


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    x = float(value)
    return x if math.isfinite(x) else None


def _stats(values: Sequence[float]) -> tuple[float, float, float, float] | None:
    if not values:
        return None
    mean = math.fsum(values) / len(values)
    std = math.sqrt(math.fsum((v - mean) ** 2 for v in values) / len(values))
    return mean, std, min(values), max(values)


def aggregate(rows: Sequence[Row], metrics: Sequence[str]) -> list[ConfigStats]:
    """Statistics per (scenario, configuration), in the order the configurations first appear."""
    groups: dict[tuple[str, str], list[Row]] = {}
    for r in rows:
        groups.setdefault((r.job.scenario, r.job.config), []).append(r)
    out: list[ConfigStats] = []
    for (scenario, config), members in groups.items():
        stats: dict[str, tuple[float, float, float, float] | None] = {}
        counts: dict[str, int] = {}
        for m in metrics:
            values = [x for r in members if r.metrics and (x := _number(r.metrics.get(m))) is not None]
            stats[m] = _stats(values)
            counts[m] = len(values)
        first = members[0].job
        out.append(
            ConfigStats(
                scenario=scenario,
                config=config,
                config_index=first.config_index,
                grid=first.grid,
                runs=len(members),
                failed=sum(r.error is not None for r in members),
                passed=sum(r.passed for r in members),
                stats=stats,
                counts=counts,
            )
        )
    return out


def write_summary_csv(
    path: Path, groups: Sequence[ConfigStats], grid_keys: Sequence[str], metrics: Sequence[str]
) -> None:
    def cells(g: ConfigStats) -> list[str]:
        stat_cells: list[str] = []
        for m in metrics:
            s = g.stats.get(m)
            stat_cells.extend(format_value(v) for v in (s if s is not None else (None,) * len(STAT_NAMES)))
            stat_cells.append(str(g.counts.get(m, 0)))
        return [
            g.scenario,
            g.config,
            *(format_value(v) for _, v in g.grid),
            str(g.runs),
            str(g.failed),
            format_value(g.pass_rate),
            *stat_cells,
        ]

    _write_csv(path, summary_header(grid_keys, metrics), (cells(g) for g in groups))


def rank(groups: Sequence[ConfigStats], metric: str, higher: bool, *, top: int = 5) -> list[dict[str, Any]]:
    """The `top` best configurations of each scenario by the mean of `metric` over its seeds.

    Configurations without a value rank last; ties go to the higher pass rate, then to the
    configuration given first.
    """
    best: list[dict[str, Any]] = []
    scenarios = list(dict.fromkeys(g.scenario for g in groups))
    for scenario in scenarios:
        members = [g for g in groups if g.scenario == scenario]

        def value(g: ConfigStats) -> float | None:
            if metric == "pass_rate":
                return g.pass_rate
            s = g.stats.get(metric)
            return None if s is None else s[0]

        def order(g: ConfigStats) -> tuple[int, float, float, int]:
            v = value(g)
            if v is None:
                return (1, 0.0, -g.pass_rate, g.config_index)
            return (0, -v if higher else v, -g.pass_rate, g.config_index)

        for i, g in enumerate(sorted(members, key=order)[:top], start=1):
            s = g.stats.get(metric) if metric != "pass_rate" else None
            best.append(
                {
                    "rank": i,
                    "scenario": scenario,
                    "config": g.config,
                    "grid": dict(g.grid),
                    "metric": metric,
                    "higher_is_better": higher,
                    "value": value(g),
                    "std": None if s is None else s[1],
                    "min": None if s is None else s[2],
                    "max": None if s is None else s[3],
                    "runs": g.runs,
                    "failed": g.failed,
                    "pass_rate": g.pass_rate,
                }
            )
    return best
