"""`dvnfc compare`: every scenario x variant x seed in closed loop, side by side.

A *variant* is a controller variant of SPEC `controller.variant` (`dvnfc`, `paper`, `rigid`),
optionally followed by ablations joined with `+` (`dvnfc+fusion_off`, `rigid+rprop-`); each
ablation is a fixed list of `--set` overrides (`ABLATIONS`). `--ablations` adds the rows
`DEFAULT_ABLATIONS` (fusion off, the paper's fusion, Rprop- and iRprop- instead of iRPROP+,
all on the dvnfc variant).

Each job's scenario is the file, then `--set`, then the variant's overrides, then the seed and
`--duration` (so a row is what its name says). Every job's scenario is resolved and validated
before anything runs. Runs go to `DIR/runs/<scenario>/<variant>/seed-<n>/` (summary.json and the
resolved scenario.yaml; the log and trajectories only with `keep_logs`); a run directory that
already holds the finished run of the same resolved scenario, camera and dvnfc version is
reused, so the same command again only runs what is missing (`force` re-runs everything).

Outputs (SPEC "Commands"):
- `DIR/compare.csv`: one row per scenario, variant and seed: `scenario`, `variant`, `seed`, then
  every metric name of summary.json (`METRIC_NAMES` order, then any other metric the runs
  report, sorted), then `pass` (the run met its scenario's `expect`: true/false) and `error` (why
  a run that raised has empty metrics; empty otherwise). Floats with `repr`, null as an empty cell.
- `DIR/compare.md`: per scenario and variant the mean ± population standard deviation over the
  seeds of `TABLE_METRICS` and the pass rate of the scenario's `expect`; the variants' overrides;
  and, when both `dvnfc` and `rigid` ran, the dvnfc-vs-rigid verdict on the scenarios with the
  tower or an obstacle (`verdict`).
- `DIR/compare.json`: the report (`--json` prints it), every row included (with `pass`).
"""

from __future__ import annotations

import contextlib
import csv
import datetime as _dt
import json
import math
import shlex
import shutil
import sys
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dvnfc_cli import __version__
from dvnfc_cli.config import Scenario, Variant
from dvnfc_cli.errors import InputError, Interrupted, stop_signal
from dvnfc_cli.io import atomic
from dvnfc_cli.io.atomic import replacing
from dvnfc_cli.io.output_dir import claimed_output_dir
from dvnfc_cli.scenario import (
    METRIC_NAMES,
    check_duration_option,
    dump_scenario_yaml,
    load_scenario,
    resolve_scenario,
)
from dvnfc_cli.signals import sigterm_as_interrupt

__all__ = [
    "ABLATIONS",
    "DEFAULT_ABLATIONS",
    "TABLE_METRICS",
    "CompareJob",
    "CompareRequest",
    "CompareRow",
    "GroupStats",
    "VariantSpec",
    "aggregate",
    "command_line",
    "default_compare_dir",
    "format_table",
    "parse_variants",
    "render_markdown",
    "run_compare",
    "verdict",
]

CSV_FILE = "compare.csv"
MD_FILE = "compare.md"
JSON_FILE = "compare.json"
UNDER_WAY = (
    "**A comparison into this directory is under way, or was killed: the report below is an "
    "earlier one, and its runs may be gone (see compare.json).**"
)
"""The first line of compare.md while a comparison runs (it stays there if it is killed)."""

ABLATIONS: dict[str, tuple[tuple[str, ...], str]] = {
    "fusion_off": (("fusion.enabled=false",), "no fusion: each UAV on its own filter"),
    "fusion_paper": (("fusion.mode=paper",), "the paper's fusion (Algorithm 1 verbatim) instead of aged"),
    "irprop+": (("controller.optimizer=irprop+",), "iRPROP+ (the default optimizer)"),
    "irprop-": (("controller.optimizer=irprop-",), "iRprop- instead of iRPROP+"),
    "rprop+": (("controller.optimizer=rprop+",), "Rprop+ instead of iRPROP+"),
    "rprop-": (("controller.optimizer=rprop-",), "Rprop- instead of iRPROP+"),
}
"""Ablation name -> (the `--set` overrides it applies, what it means)."""

DEFAULT_ABLATIONS: tuple[str, ...] = (
    "dvnfc+fusion_off",
    "dvnfc+fusion_paper",
    "dvnfc+rprop-",
    "dvnfc+irprop-",
)
"""The rows `--ablations` adds (after the `--variants`, skipping any already listed)."""

TABLE_METRICS: tuple[tuple[str, str, int], ...] = (
    ("visibility_any", "visibility_any", 3),
    ("visibility_all", "visibility_all", 3),
    ("human_rmse_m", "human RMSE [m]", 3),
    ("standoff_error_rmse_m", "standoff RMSE [m]", 2),
    ("settling_time_s", "settling [s]", 1),
    ("min_obstacle_clearance_m", "clearance [m]", 2),
    ("min_uav_separation_m", "separation [m]", 2),
    ("collisions", "collisions", 1),
    ("controller_step_ms_p50", "step p50 [ms]", 2),
)
"""(metric, column title, decimals) of the printed and markdown tables."""

VERDICT_DECIMALS = {"visibility_any": 3, "human_rmse_m": 3}
"""The verdict compares the means rounded to these decimals (as the table shows them)."""


@dataclass(frozen=True)
class VariantSpec:
    name: str
    """As given: `dvnfc`, `rigid+fusion_off`, ..."""
    overrides: tuple[str, ...]
    """The `--set` overrides that make it (`controller.variant=...` first, then the ablations')."""


@dataclass(frozen=True)
class CompareRequest:
    scenarios: tuple[str, ...]
    variants: str = "dvnfc,paper,rigid"
    seeds: str = "0:5"
    """`A:B` is the half-open range A..B-1, `N` is seed N, or a comma list of them."""
    camera: str = "geometric"
    overrides: tuple[str, ...] = ()
    duration_s: float | None = None
    ablations: bool = False
    out_dir: Path | None = None
    workers: int = 2
    """Parallel runs (a 'spawn' process pool); 1 runs them one after the other in this process."""
    keep_logs: bool = False
    """Keep each run's run.mcap and trajectories/ (by default only summary.json and scenario.yaml)."""
    force: bool = False
    """Re-run jobs whose finished run is already in DIR."""
    progress: bool = False
    command: str | None = None
    """The command line quoted in compare.md (default: rebuilt from this request by `command_line`)."""


@dataclass(frozen=True)
class CompareJob:
    scenario: str
    """The scenario's `name`."""
    variant: str
    seed: int
    run_dir: str
    """Absolute run directory."""
    source: str
    """The scenario file."""
    scenario_obj: Scenario
    resolved_yaml: str
    camera: str
    keep_logs: bool


@dataclass(frozen=True)
class CompareRow:
    scenario: str
    variant: str
    seed: int
    metrics: dict[str, Any] | None
    """summary.json's metrics as written (non-finite values are null); None when the job raised."""
    passed: bool
    error: str | None
    run_dir: str


@dataclass
class GroupStats:
    scenario: str
    variant: str
    runs: int = 0
    passed: int = 0
    errors: int = 0
    stats: dict[str, tuple[float, float, int] | None] = field(default_factory=dict)
    """metric -> (mean, population std, number of runs with a value), or None without any."""


def command_line(req: CompareRequest, out_dir: Path | None = None) -> str:
    """The `dvnfc compare ...` command that makes this comparison."""
    parts = ["dvnfc", "compare", *req.scenarios, "--variants", req.variants, "--seeds", req.seeds]
    parts += ["--camera", req.camera]
    for o in req.overrides:
        parts += ["--set", o]
    if req.duration_s is not None:
        parts += ["--duration", repr(float(req.duration_s))]
    if req.ablations:
        parts.append("--ablations")
    if out_dir is not None:
        parts += ["--out", str(out_dir)]
    return shlex.join(parts)


def default_compare_dir() -> Path:
    return Path("runs") / f"compare-{_dt.datetime.now().strftime('%Y%m%d-%H%M%S')}"


# -- variants ----------------------------------------------------------------------------------


def parse_variants(text: str, *, ablations: bool = False) -> tuple[VariantSpec, ...]:
    """`"dvnfc,rigid+fusion_off"` -> VariantSpecs; `ablations` appends `DEFAULT_ABLATIONS`."""
    names = [s.strip() for s in text.split(",")]
    if not any(names):
        raise InputError(f"--variants: expected a comma list of variants, got {text!r}")
    if not all(names):
        raise InputError(f"--variants: an empty item in {text!r} (expected v1,v2,...)")
    if ablations:
        names += [a for a in DEFAULT_ABLATIONS if a not in names]
    bases = [v.value for v in Variant]
    out: list[VariantSpec] = []
    seen: set[str] = set()
    for name in names:
        if name in seen:
            raise InputError(f"--variants: {name!r} is given twice")
        seen.add(name)
        base, sep, rest = name.partition("+")
        if base not in bases:
            raise InputError(
                f"--variants: {name!r}: the variant must start with one of {', '.join(bases)} "
                f"(then +ablation...), got {base!r}"
            )
        overrides = [f"controller.variant={base}"]
        set_by: dict[str, str] = {}
        """Override key -> the ablation that set it: two that set one key contradict each other
        (the later would win: `rprop-+irprop-`), and one given twice is a typo."""
        for a in _split_ablations(name, rest) if sep else ():
            for o in ABLATIONS[a][0]:
                key = o.partition("=")[0]
                if key in set_by:
                    why = "is given twice" if set_by[key] == a else f"and {set_by[key]!r} both set {key}"
                    raise InputError(f"--variants: {name!r}: ablation {a!r} {why}")
                set_by[key] = a
            overrides += ABLATIONS[a][0]
        out.append(VariantSpec(name, tuple(overrides)))
    return tuple(out)


def _split_ablations(name: str, rest: str) -> list[str]:
    """The ablations after `base+` of a variant name: `"rprop-+fusion_off"` -> both. Names may end in
    `+` themselves (`irprop+`, `rprop+`), so they are matched longest first, not split on `+`."""
    found: list[str] = []
    known = sorted(ABLATIONS, key=len, reverse=True)
    while True:
        a = next((k for k in known if rest.startswith(k)), None)
        if a is not None and len(rest) > len(a) and not (a.endswith("+") or rest[len(a)] == "+"):
            a = None  # `fusion_offx`: a known name followed by more than a `+`
        if a is None:
            bad = rest.split("+", 1)[0]
            raise InputError(
                f"--variants: {name!r}: unknown ablation {bad!r} (known: {', '.join(ABLATIONS)})"
            )
        found.append(a)
        rest = rest[len(a) :]
        if not rest:
            return found
        rest = rest[1:] if rest.startswith("+") else rest


def _parse_seeds(text: str) -> tuple[int, ...]:
    from dvnfc_cli.sweep.plan import parse_seeds

    return parse_seeds(text)


# -- jobs --------------------------------------------------------------------------------------


def build_jobs(
    req: CompareRequest, variants: Sequence[VariantSpec], seeds: Sequence[int], out_dir: Path
) -> list[CompareJob]:
    """Every job's scenario resolved and validated (ScenarioError before anything runs)."""
    from dvnfc_cli.sweep.plan import job_key

    jobs: list[CompareJob] = []
    names: dict[str, tuple[str, str]] = {}
    """Scenario name -> (its file, the argument as typed) of the first argument that gave it."""
    for arg in req.scenarios:
        path = resolve_scenario(arg)
        first = True
        same_run: dict[str, str] = {}
        for v in variants:
            for seed in seeds:
                overrides = [*req.overrides, *v.overrides, f"seed={seed}"]
                if req.duration_s is not None:
                    overrides.append(f"duration_s={req.duration_s!r}")
                sc = load_scenario(path, overrides)
                other = same_run.setdefault(job_key(sc, req.camera), v.name)
                if other != v.name:  # e.g. dvnfc+irprop+ is dvnfc: two rows of one run
                    raise InputError(
                        f"--variants: {v.name!r} and {other!r} are the same run of {sc.name} "
                        "(the same resolved scenario); list one of them"
                    )
                if first and sc.name in names:
                    # the same name twice would share run directories and lose rows
                    first_path, first_arg = names[sc.name]
                    same = Path(first_path).resolve() == path.resolve()
                    raise InputError(
                        f"scenario {sc.name!r} is given twice ({first_arg} and {arg})"
                        if same
                        else f"two scenarios are both named {sc.name!r} ({first_path} and {path}); "
                        "compare needs unique names"
                    )
                names.setdefault(sc.name, (str(path), arg))
                first = False
                run_dir = (out_dir / "runs" / sc.name / v.name / f"seed-{seed}").resolve()
                jobs.append(
                    CompareJob(
                        scenario=sc.name,
                        variant=v.name,
                        seed=seed,
                        run_dir=str(run_dir),
                        source=str(path),
                        scenario_obj=sc,
                        resolved_yaml=dump_scenario_yaml(sc),
                        camera=req.camera,
                        keep_logs=req.keep_logs,
                    )
                )
    return jobs


def load_done(job: CompareJob) -> dict[str, Any] | None:
    """The summary of the finished run of exactly this job in its run directory, or None."""
    run_dir = Path(job.run_dir)
    try:
        summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
        resolved = (run_dir / "scenario.yaml").read_text(encoding="utf-8")
    except (OSError, ValueError):
        return None
    if (
        not isinstance(summary, dict)
        or summary.get("partial", True)
        or summary.get("camera") != job.camera
        or summary.get("dvnfc_version") != __version__
        or not isinstance(summary.get("metrics"), dict)
        or resolved != job.resolved_yaml
    ):
        return None
    return summary


def _one_line(err: BaseException) -> str:
    text = " ".join(str(err).split())
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def run_job(job: CompareJob) -> CompareRow:
    """One closed-loop run (`simulate_scenario`, images off); never raises for a failing run."""
    from dvnfc_cli.commands.simulate import SimulateRequest, simulate_scenario

    run_dir = Path(job.run_dir)
    try:
        summary = simulate_scenario(
            job.scenario_obj,
            SimulateRequest(out_dir=run_dir, camera=job.camera, images="none", force=True),
            source=job.source,
        )
        metrics = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))["metrics"]
        if not job.keep_logs:
            (run_dir / "run.mcap").unlink(missing_ok=True)
            shutil.rmtree(run_dir / "trajectories", ignore_errors=True)
        return CompareRow(
            job.scenario, job.variant, job.seed, metrics, bool(summary["pass"]), None, job.run_dir
        )
    except KeyboardInterrupt:
        raise
    except Exception as err:
        return CompareRow(job.scenario, job.variant, job.seed, None, False, _one_line(err), job.run_dir)


def _failed_row(job: CompareJob, error: str) -> CompareRow:
    return CompareRow(job.scenario, job.variant, job.seed, None, False, error, job.run_dir)


def _pooled(jobs: Sequence[CompareJob], n: int) -> Generator[CompareRow, None, None]:
    """The runs on the sweep's crash-tolerant 'spawn' pool of `n` processes, as they finish: a
    run whose worker dies is re-run alone and recorded as failed if that one dies too."""
    from dvnfc_cli.sweep.executors import crash_tolerant_pool

    return crash_tolerant_pool(jobs, n, run_job, failed=_failed_row)


@contextlib.contextmanager
def _results(jobs: Sequence[CompareJob], workers: int) -> Iterator[Iterator[CompareRow]]:
    if workers <= 1 or len(jobs) <= 1:
        yield (run_job(j) for j in jobs)
        return
    rows = _pooled(jobs, min(workers, len(jobs)))
    try:
        yield rows
    finally:
        rows.close()  # a stop in the consumer (Ctrl-C) ends the pool's processes


# -- tables ------------------------------------------------------------------------------------


def metric_columns(rows: Sequence[CompareRow]) -> list[str]:
    extra = sorted({k for r in rows if r.metrics for k in r.metrics} - set(METRIC_NAMES))
    return [*METRIC_NAMES, *extra]


def _cell(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value) if math.isfinite(value) else ""
    return str(value)


def write_csv(path: Path, rows: Sequence[CompareRow], metrics: Sequence[str]) -> None:
    with replacing(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(["scenario", "variant", "seed", *metrics, "pass", "error"])
        for r in rows:
            m = r.metrics or {}
            cells = (_cell(m.get(k)) for k in metrics)
            w.writerow([r.scenario, r.variant, r.seed, *cells, str(r.passed).lower(), r.error or ""])


def _number(value: Any) -> float | None:
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    v = float(value)
    return v if math.isfinite(v) else None


def aggregate(rows: Sequence[CompareRow], metrics: Sequence[str]) -> list[GroupStats]:
    """Per (scenario, variant), in first-seen order: runs, passes, errors, mean and spread."""
    groups: dict[tuple[str, str], GroupStats] = {}
    values: dict[tuple[str, str], dict[str, list[float]]] = {}
    for r in rows:
        key = (r.scenario, r.variant)
        g = groups.setdefault(key, GroupStats(r.scenario, r.variant))
        g.runs += 1
        g.passed += r.passed
        g.errors += r.error is not None
        vals = values.setdefault(key, {m: [] for m in metrics})
        for m in metrics:
            v = _number((r.metrics or {}).get(m))
            if v is not None:
                vals[m].append(v)
    for key, g in groups.items():
        for m in metrics:
            xs = values[key][m]
            if not xs:
                g.stats[m] = None
                continue
            mean = math.fsum(xs) / len(xs)
            std = math.sqrt(math.fsum((x - mean) ** 2 for x in xs) / len(xs))
            g.stats[m] = (mean, std, len(xs))
    return list(groups.values())


def _fmt_stat(g: GroupStats, metric: str, decimals: int) -> str:
    s = g.stats.get(metric)
    if s is None:
        return "-"
    mean, std, n = s
    text = f"{mean:.{decimals}f} ± {std:.{decimals}f}" if g.runs > 1 else f"{mean:.{decimals}f}"
    if n < g.runs:
        text += f" [{n}/{g.runs}]"
    return text


def _table_rows(groups: Sequence[GroupStats]) -> tuple[list[str], list[list[str]]]:
    header = ["scenario", "variant", "pass", *(title for _, title, _ in TABLE_METRICS)]
    body = []
    for g in groups:
        passed = f"{g.passed}/{g.runs}" + (f" ({g.errors} err)" if g.errors else "")
        body.append([g.scenario, g.variant, passed, *(_fmt_stat(g, m, d) for m, _, d in TABLE_METRICS)])
    return header, body


MIN_TABLE_METRICS = 2
"""Metric columns a narrow terminal's table keeps at least (visibility_any, visibility_all)."""


def format_table(groups: Sequence[GroupStats], width: int | None = None) -> str:
    """The comparison as aligned text (what the command prints). With `width` (a terminal's), the
    last metric columns are left out until the table fits, and a line names them: a table wider
    than the terminal wraps into something no one can read (compare.md has every column)."""
    header, body = _table_rows(groups)
    rows = [header, *body]
    widths = [max(len(r[i]) for r in rows) for i in range(len(header))]
    keep = len(header)
    while width is not None and keep > 3 + MIN_TABLE_METRICS and sum(widths[:keep]) + 2 * (keep - 1) > width:
        keep -= 1
    lines = [
        "  ".join(
            c.ljust(w) if i < 3 else c.rjust(w)
            for i, (c, w) in enumerate(zip(r[:keep], widths[:keep], strict=True))
        )
        for r in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths[:keep]))
    if keep < len(header):
        lines.append(f"(not shown at this width: {', '.join(header[keep:])}; compare.md has every column)")
    return "\n".join(line.rstrip() for line in lines)


def _md_table(groups: Sequence[GroupStats]) -> list[str]:
    header, body = _table_rows(groups)
    out = [
        "| " + " | ".join(header) + " |",
        "|" + "|".join("---" if i < 2 else "--:" for i in range(len(header))) + "|",
    ]
    out += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in body]
    return out


def _has_structure(sc: Scenario) -> bool:
    return sc.world.tower is not None or bool(sc.world.obstacles)


def verdict(
    groups: Sequence[GroupStats], structured: dict[str, bool], *, ours: str = "dvnfc", baseline: str = "rigid"
) -> dict[str, Any] | None:
    """`ours` vs `baseline` on visibility_any (higher is better) and human_rmse_m (lower is better),
    per scenario with the tower or an obstacle, on the means rounded as the table shows them.

    At least as good: no worse on either metric; strictly better: at least as good and better on
    one of them. None when either variant is missing."""
    by = {(g.scenario, g.variant): g for g in groups}
    scen = [s for s in dict.fromkeys(g.scenario for g in groups) if structured.get(s)]
    rows: list[dict[str, Any]] = []
    for s in scen:
        a, b = by.get((s, ours)), by.get((s, baseline))
        if a is None or b is None:
            continue

        def mean(g: GroupStats, m: str) -> float | None:
            st = g.stats.get(m)
            return None if st is None else round(st[0], VERDICT_DECIMALS[m])

        va, vb = mean(a, "visibility_any"), mean(b, "visibility_any")
        ra, rb = mean(a, "human_rmse_m"), mean(b, "human_rmse_m")
        va_, vb_ = (va if va is not None else -math.inf), (vb if vb is not None else -math.inf)
        ra_, rb_ = (ra if ra is not None else math.inf), (rb if rb is not None else math.inf)
        at_least = va_ >= vb_ and ra_ <= rb_
        strictly = at_least and (va_ > vb_ or ra_ < rb_)
        rows.append(
            {
                "scenario": s,
                "visibility_any": [va, vb],
                "human_rmse_m": [ra, rb],
                "at_least_as_good": at_least,
                "strictly_better": strictly,
            }
        )
    if not rows:
        return None
    n = len(rows)
    n_ok = sum(bool(r["at_least_as_good"]) for r in rows)
    n_strict = sum(bool(r["strictly_better"]) for r in rows)
    return {
        "ours": ours,
        "baseline": baseline,
        "scenarios": rows,
        "at_least_as_good": n_ok,
        "strictly_better": n_strict,
        "of": n,
        "claim_holds": n_ok == n and 2 * n_strict >= n,
    }


def render_markdown(
    groups: Sequence[GroupStats],
    variants: Sequence[VariantSpec],
    *,
    camera: str,
    seeds: Sequence[int],
    overrides: Sequence[str],
    duration_s: float | None,
    command: str | None,
    ver: dict[str, Any] | None,
    unfinished: str | None = None,
) -> str:
    """compare.md; `unfinished` says how far an interrupted comparison got (`4 of 6 runs`)."""
    seeds_text = ", ".join(str(s) for s in seeds)
    lines = [
        "# dvnfc compare",
        "",
        f"dvnfc {__version__}; camera `{camera}`; seeds {seeds_text}"
        + (f"; duration {duration_s!r} s" if duration_s is not None else "")
        + (f"; `--set {' '.join(overrides)}`" if overrides else "")
        + ".",
    ]
    if command:
        lines += ["", "```", command, "```"]
    if unfinished is not None:
        lines += [
            "",
            f"**Interrupted: {unfinished} finished.** The tables hold those only; the same command "
            "again runs the rest.",
        ]
    lines += [
        "",
        "Mean ± population standard deviation over the seeds; `[n/N]`: only n of N runs reported a "
        "value (`settling_time_s` is null for a run that never settled, clearance without "
        "obstacles). `pass`: runs that met the scenario's own `expect` block.",
        "",
        *_md_table(groups),
        "",
        "Variants:",
        "",
    ]
    for v in variants:
        lines.append(f"- `{v.name}`: " + ", ".join(f"`{o}`" for o in v.overrides))
    if ver is not None:
        lines += [
            "",
            f"## {ver['ours']} vs {ver['baseline']} (scenarios with the tower or an obstacle)",
            "",
            "Means rounded as in the table; at least as good: visibility_any no lower and human RMSE "
            "no higher; strictly better: at least as good and better on one of the two.",
            "",
            f"| scenario | visibility_any {ver['ours']} / {ver['baseline']} | human RMSE [m] "
            f"{ver['ours']} / {ver['baseline']} | at least as good | strictly better |",
            "|---|--:|--:|:-:|:-:|",
        ]

        def pair(p: list[float | None], d: int) -> str:
            return " / ".join("-" if x is None else f"{x:.{d}f}" for x in p)

        for r in ver["scenarios"]:
            lines.append(
                f"| {r['scenario']} | {pair(r['visibility_any'], 3)} | {pair(r['human_rmse_m'], 3)} | "
                f"{'yes' if r['at_least_as_good'] else 'no'} | {'yes' if r['strictly_better'] else 'no'} |"
            )
        lines += [
            "",
            f"{ver['ours']} is at least as good as {ver['baseline']} in {ver['at_least_as_good']} of "
            f"{ver['of']} scenarios and strictly better in {ver['strictly_better']} of {ver['of']}.",
        ]
    return "\n".join(lines) + "\n"


# -- the command -------------------------------------------------------------------------------


def _check(req: CompareRequest) -> None:
    if not req.scenarios:
        raise InputError("compare needs at least one scenario")
    if req.camera not in ("rendered", "geometric"):
        raise InputError(f"--camera must be rendered or geometric, not {req.camera!r}")
    if req.workers < 1:
        raise InputError(f"--workers must be >= 1, got {req.workers}")
    check_duration_option(req.duration_s)
    from dvnfc_cli.sweep.plan import check_set_against_options

    check_set_against_options(req.overrides, seeds_given=True, duration_given=req.duration_s is not None)


def _bar(total: int, skipped: int, enabled: bool) -> Any:
    from tqdm import tqdm

    desc = f"compare ({skipped} done before)" if skipped else "compare"
    return tqdm(total=total, unit="run", desc=desc, file=sys.stderr, dynamic_ncols=True, disable=not enabled)


def run_compare(req: CompareRequest, *, on_row: Callable[[CompareRow], None] | None = None) -> dict[str, Any]:
    """Run (or finish) a comparison and write its files; returns the report (`--json`).

    Bad input raises InputError / ScenarioError before any run; Ctrl-C writes the tables of what
    finished and raises Interrupted (the same command again runs only the rest)."""
    _check(req)
    variants = parse_variants(req.variants, ablations=req.ablations)
    seeds = _parse_seeds(req.seeds)
    out_dir = req.out_dir if req.out_dir is not None else default_compare_dir()
    jobs = build_jobs(req, variants, seeds, out_dir)
    with claimed_output_dir(out_dir, owned=(JSON_FILE, CSV_FILE, MD_FILE)):
        return _run_jobs(req, variants, seeds, jobs, out_dir, on_row)


def _run_jobs(
    req: CompareRequest,
    variants: Sequence[VariantSpec],
    seeds: Sequence[int],
    jobs: list[CompareJob],
    out_dir: Path,
    on_row: Callable[[CompareRow], None] | None,
) -> dict[str, Any]:
    """The runs not finished before, then the tables and the report."""

    done: dict[int, CompareRow] = {}
    todo: list[int] = []
    for i, job in enumerate(jobs):
        summary = None if req.force else load_done(job)
        if summary is None:
            todo.append(i)
        else:
            done[i] = CompareRow(
                job.scenario,
                job.variant,
                job.seed,
                summary["metrics"],
                bool(summary.get("pass")),
                None,
                job.run_dir,
            )
    skipped = len(done)
    # until the tables are written at the end, compare.json says the comparison is under way: a
    # compare killed outright leaves that, not an earlier comparison's complete report
    atomic.write_text(
        out_dir / JSON_FILE,
        json.dumps({"jobs": len(jobs), "finished": None, "partial": True}, indent=2, sort_keys=True) + "\n",
    )
    md = out_dir / MD_FILE
    if md.is_file() and todo:  # so does the earlier report's markdown, until this one replaces it
        old_md = md.read_text(encoding="utf-8", errors="replace")
        if not old_md.startswith(UNDER_WAY):
            atomic.write_text(md, f"{UNDER_WAY}\n\n{old_md}")
    index = {jobs[i].run_dir: i for i in todo}
    stopped_by: int | None = None
    """The signal that stopped the jobs, if one did."""
    bar = _bar(len(todo), skipped, req.progress)
    try:
        with sigterm_as_interrupt(), _results([jobs[i] for i in todo], req.workers) as results:
            for row in results:
                done[index[row.run_dir]] = row
                bar.update(1)
                if on_row is not None:
                    on_row(row)
    except KeyboardInterrupt as err:
        stopped_by = stop_signal(err)
    finally:
        bar.close()

    rows = [done[i] for i in range(len(jobs)) if i in done]
    metrics = metric_columns(rows)
    csv_path, md_path, json_path = out_dir / CSV_FILE, out_dir / MD_FILE, out_dir / JSON_FILE
    write_csv(csv_path, rows, metrics)
    groups = aggregate(rows, metrics)
    structured = {j.scenario: _has_structure(j.scenario_obj) for j in jobs}
    ver = verdict(groups, structured)
    atomic.write_text(
        md_path,
        render_markdown(
            groups,
            variants,
            camera=req.camera,
            seeds=seeds,
            overrides=req.overrides,
            duration_s=req.duration_s,
            command=req.command or command_line(req, out_dir),
            ver=ver,
            unfinished=None if stopped_by is None else f"{len(rows)} of {len(jobs)} runs",
        ),
    )
    report: dict[str, Any] = {
        "out": str(out_dir),
        "csv": str(csv_path),
        "markdown": str(md_path),
        "json": str(json_path),
        "dvnfc_version": __version__,
        "camera": req.camera,
        "seeds": list(seeds),
        "variants": [{"name": v.name, "overrides": list(v.overrides)} for v in variants],
        "jobs": len(jobs),
        "partial": stopped_by is not None,
        "finished": len(rows),
        "skipped": skipped,
        "ran": len(rows) - skipped,
        "errors": sum(r.error is not None for r in rows),
        "passed": sum(r.passed for r in rows),
        "groups": [
            {
                "scenario": g.scenario,
                "variant": g.variant,
                "runs": g.runs,
                "passed": g.passed,
                "errors": g.errors,
                "metrics": {
                    m: None if s is None else {"mean": s[0], "std": s[1], "n": s[2]}
                    for m, s in g.stats.items()
                },
            }
            for g in groups
        ],
        "verdict": ver,
        "rows": [
            {
                "scenario": r.scenario,
                "variant": r.variant,
                "seed": r.seed,
                "pass": r.passed,
                "error": r.error,
                "run_dir": r.run_dir,
                "metrics": r.metrics,
            }
            for r in rows
        ],
    }
    atomic.write_text(json_path, json.dumps(report, indent=2, sort_keys=True, allow_nan=False) + "\n")
    if stopped_by is not None:
        stop = Interrupted.with_finished("compare", f"{len(rows)} of {len(jobs)} runs", csv_path, stopped_by)
        stop.partial_summary = report  # --json prints it (compare.json) before the exit 130 (143)
        raise stop
    # on a terminal (the progress bar's), as wide as it is
    report["table"] = format_table(groups, shutil.get_terminal_size().columns if req.progress else None)
    return report


def format_report(report: dict[str, Any]) -> str:
    lines = [report["table"], ""]
    ver = report.get("verdict")
    if ver is not None:
        lines.append(
            f"{ver['ours']} vs {ver['baseline']} (tower / obstacle scenarios): at least as good in "
            f"{ver['at_least_as_good']}/{ver['of']}, strictly better in {ver['strictly_better']}/{ver['of']}"
        )
    lines.append(
        f"{report['jobs']} runs ({report['skipped']} done before, {report['errors']} errors, "
        f"{report['passed']} passed their expect); {report['csv']}, {report['markdown']}"
    )
    return "\n".join(lines)
