"""`dvnfc score RUN`: metrics, expectations, golden tolerances, APE against a reference, plots, report.

RUN is a run directory, a run's `run.mcap`, or a TUM file. A run is scored from its log (so a
run scored later equals the live summary; see dvnfc_cli.score.log_reader); with a TUM file only
`--against` (and `--plot`, which then draws the comparison) applies.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dvnfc_cli.core.metrics import DEFAULT_MAX_DIFF_S, AlignMode
from dvnfc_cli.errors import InputError, TrajectoryError
from dvnfc_cli.io.bag_reader import ROS1_MAGIC, SQLITE_MAGIC
from dvnfc_cli.io.mcap_log import MCAP_MAGIC
from dvnfc_cli.records import FloatArray
from dvnfc_cli.score.ape import ape_arrays, read_tum_fast
from dvnfc_cli.score.log_reader import LoadedRun, estimate_track, load_run, per_uav_human_error
from dvnfc_cli.score.run_metrics import check_expectations, compute_metrics, incomplete_run_failure


@dataclass(frozen=True)
class ScoreRequest:
    run: Path
    golden: Path | None = None
    against: Path | None = None
    align: str = "none"
    uav: str | None = None
    """Whose fused estimate `--against` compares (default: the run's first UAV that has one)."""
    max_diff_s: float = DEFAULT_MAX_DIFF_S
    offset_s: float = 0.0
    plot: Path | None = None
    report: Path | None = None


def input_kind(path: Path) -> str:
    """'run' (a directory, an MCAP or another log) or 'tum' (anything else: a text trajectory)."""
    p = Path(path)
    if p.is_dir():
        return "run"
    if not p.exists():
        raise InputError("no such file or directory", path=p)
    if not p.is_file():  # a pipe (`<(command)`) or a device: a text trajectory, read once
        return "tum"
    try:
        with p.open("rb") as f:
            head = f.read(16)
    except OSError as err:
        raise InputError(f"cannot read: {err.strerror}", path=p) from err
    if head.startswith((MCAP_MAGIC, ROS1_MAGIC, SQLITE_MAGIC)) or p.suffix in (".mcap", ".bag", ".db3"):
        return "run"
    return "tum"


def _json_number(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def finite_metrics(metrics: Mapping[str, Any]) -> dict[str, Any]:
    """Metrics for JSON: a non-finite float (NaN, inf) becomes null."""
    return {k: _json_number(v) for k, v in metrics.items()}


def _reference(path: Path, same: LoadedRun | None = None) -> tuple[FloatArray, FloatArray, str]:
    """The reference of `--against`: a run's worker ground truth, or a TUM file. `same` is the
    run being scored, reused when `path` is that very run."""
    if input_kind(path) == "run":
        ref = same if same is not None and _same_run(path, same) else load_run(path)
        t = np.asarray(ref.data.human_t_s, dtype=np.float64)
        p = np.asarray(ref.data.human_p_m, dtype=np.float64).reshape(-1, 3)
        if t.size == 0:
            raise TrajectoryError(f"{ref.mcap_path}: no worker ground truth to compare against")
        return t, p, f"{ref.mcap_path} /human/ground_truth/pose"
    traj = read_tum_fast(path)
    return traj.t_s, traj.p_world_m, str(path)


def _same_run(path: Path, run: LoadedRun) -> bool:
    p = Path(path)
    target = p / "run.mcap" if p.is_dir() else p
    try:
        return target.resolve() == run.mcap_path.resolve()
    except OSError:
        return False


def _estimate(run: LoadedRun, uav: str | None) -> tuple[FloatArray, FloatArray, str]:
    """`--uav`'s fused estimate; by default the first UAV's that has one (a UAV that failed at the
    start, or never saw the worker, has none)."""
    if uav is None:
        uav = next((u for u in run.data.uav_ids if estimate_track(run.data, u)[0].size), run.data.uav_ids[0])
    uid = uav
    t, p = estimate_track(run.data, uid)
    if t.size == 0:
        raise TrajectoryError(f"{run.mcap_path}: {uid} published no fused estimate (/{uid}/human_estimate)")
    return t, p, f"{run.mcap_path} /{uid}/human_estimate"


def _ape(
    req: ScoreRequest,
    ref: tuple[FloatArray, FloatArray, str],
    est: tuple[FloatArray, FloatArray, str],
) -> tuple[Any, dict[str, Any]]:
    t_ref, p_ref, ref_name = ref
    t_est, p_est, est_name = est
    res = ape_arrays(
        t_ref,
        p_ref,
        t_est,
        p_est,
        align=req.align,
        max_diff_s=req.max_diff_s,
        offset_s=req.offset_s,
        ref_name=ref_name,
        est_name=est_name,
    )
    against = {
        "reference": ref_name,
        "estimate": est_name,
        "align": str(AlignMode(req.align).value),
        "t_max_diff_s": req.max_diff_s,
        "t_offset_s": req.offset_s,
    }
    if res.alignment is not None:
        against["alignment"] = {
            "R": res.alignment.R.tolist(),
            "t_m": res.alignment.t_m.tolist(),
            "scale": res.alignment.scale,
        }
    return res, against


def _plotted_estimate(
    res: Any, est: tuple[FloatArray, FloatArray, str], offset_s: float
) -> tuple[FloatArray, FloatArray]:
    """The estimate as the APE saw it, for the comparison plot (as evo_ape --plot): stamps
    shifted by `--t-offset`, positions mapped by the `--align` transform when there is one."""
    t, p = np.asarray(est[0], dtype=np.float64), np.asarray(est[1], dtype=np.float64)
    if res.alignment is not None:
        p = res.alignment.apply(p)
    return t + offset_s, p


def _aligned(req: ScoreRequest) -> str:
    return "" if req.align == "none" else f" (aligned, {req.align})"


def _check_options(req: ScoreRequest) -> None:
    try:
        AlignMode(req.align)
    except ValueError:
        raise InputError(f"--align must be none, se3 or sim3, not {req.align!r}") from None
    if not (math.isfinite(req.max_diff_s) and req.max_diff_s >= 0):
        raise InputError(f"--t-max-diff must be a non-negative number of seconds, not {req.max_diff_s!r}")
    if not math.isfinite(req.offset_s):
        raise InputError(f"--t-offset must be finite, not {req.offset_s!r}")
    if req.plot is not None and req.plot.suffix.lower() != ".png":
        raise InputError(f"--plot {req.plot}: the figure is written as PNG: give a file name ending in .png")
    if req.against is None:  # the APE's own options mean nothing without its reference
        for given, name in (
            (req.uav is not None, "--uav chooses the estimate that --against compares"),
            (req.align != AlignMode.NONE.value, "--align aligns the estimate to --against's reference"),
            (req.max_diff_s != DEFAULT_MAX_DIFF_S, "--t-max-diff associates poses with --against's"),
            (req.offset_s != 0.0, "--t-offset shifts the estimate against --against's reference"),
        ):
            if given:
                raise InputError(f"{name}; add --against")


def score_tum(req: ScoreRequest) -> dict[str, Any]:
    """A TUM estimate against `--against` (a TUM file or a run's worker ground truth)."""
    for given, name in ((req.golden, "--golden"), (req.report, "--report"), (req.uav, "--uav")):
        if given is not None:
            raise InputError(f"{name} needs a run (directory or run.mcap), not a TUM file", path=req.run)
    if req.against is None:
        raise InputError(
            "a TUM file is scored against a reference: add --against REF_RUN_OR_TUM", path=req.run
        )
    est = read_tum_fast(req.run)
    ref = _reference(req.against)
    est_track = (est.t_s, est.p_world_m, str(req.run))
    res, against = _ape(req, ref, est_track)
    result: dict[str, Any] = {
        "run": str(req.run),
        "kind": "tum",
        "metrics": {},
        "pass": True,
        "failures": [],
        "ape": res.to_json(),
        "against": against,
    }
    if req.plot is not None:
        from dvnfc_cli.score.plots import plot_trajectory_comparison

        t_plot, p_plot = _plotted_estimate(res, est_track, req.offset_s)
        plot_trajectory_comparison(
            ref[0],
            ref[1],
            t_plot,
            p_plot,
            req.plot,
            title=f"{req.run} against {req.against}{_aligned(req)}",
            errors=(t_plot[res.idx_est], res.errors_m),
        )
        result["plot"] = str(req.plot)
    return result


def _refuse_replacing_inputs(req: ScoreRequest) -> None:
    """`--plot` / `--report` must not write over what is scored or compared (`score RUN --report
    RUN/run.mcap` replaced the log with the report): one error line before anything is written."""
    from dvnfc_cli.commands.simulate import RUN_FILES, refuse_replacing

    run_files = [req.run / name for name in RUN_FILES] if req.run.is_dir() else [req.run]
    inputs = [*run_files, *(p for p in (req.against, req.golden) if p is not None)]
    for path, option in ((req.plot, "--plot"), (req.report, "--report")):
        if path is not None:
            refuse_replacing(path, option, run_dir=None, inputs=inputs)


def score_run(req: ScoreRequest) -> dict[str, Any]:
    """Score a run directory or run.mcap (see the module docstring); returns the result document."""
    _check_options(req)
    _refuse_replacing_inputs(req)
    if input_kind(req.run) == "tum":
        return score_tum(req)
    # a log without the worker's truth (a replay of another project's bag) has nothing to score
    # by itself; its fused estimate against a reference, and its figure, it has
    wants_truth = req.golden is not None or (req.against is None and req.plot is None and req.report is None)
    run = load_run(req.run, require_worker_truth=wants_truth)
    sc = run.scenario
    metrics = compute_metrics(run.data)
    failures: list[dict[str, Any]] = [
        {**f, "check": "expect"} for f in check_expectations(metrics, sc.expect)
    ]
    incomplete = run.incomplete
    if incomplete is not None:  # a run cut short does not pass, whatever its metrics say
        failures.append(
            {**incomplete_run_failure(run.data.sim_s, sc.duration_s, incomplete), "check": "complete"}
        )
    result: dict[str, Any] = {
        "run": str(req.run),
        "kind": "run",
        "scenario": sc.name,
        "seed": sc.seed,
        "camera": run.camera,
        "partial": incomplete is not None,
        **({"partial_reason": incomplete} if incomplete is not None else {}),
        "metrics": finite_metrics(metrics),
        "expect": dict(sc.expect),
        "per_uav": per_uav_human_error(run.data),
    }
    plot_dir = req.report.parent if req.report is not None else run.run_dir
    golden_plots: list[Path] = []
    if req.golden is not None:
        from dvnfc_cli.score.golden import compare_to_golden, find_golden_dir

        gdir = find_golden_dir(req.golden, sc.name)
        check = compare_to_golden(run, gdir, plot_dir=plot_dir, soft_plots=True)
        failures.extend(check.failures)
        golden_plots = check.plots
        result["golden"] = {
            "dir": str(gdir),
            "pass": check.passed,
            "trajectories": check.deviations,
            "metrics": finite_metrics(check.golden.metrics),
            "scenario_changed": check.scenario_changed,
            "scenario_diff": check.scenario_diff,
            "camera_changed": check.camera_changed,
            "default_tolerances": check.golden.default_tolerances,
            "plots": [str(p) for p in check.plots],
        }
        if check.plot_error is not None:
            result["golden"]["plot_error"] = check.plot_error
    ape_res = None
    ref: tuple[FloatArray, FloatArray, str] | None = None
    est: tuple[FloatArray, FloatArray, str] | None = None
    if req.against is not None:
        ref = _reference(req.against, run)
        est = _estimate(run, req.uav)
        ape_res, against = _ape(req, ref, est)
        result["ape"] = ape_res.to_json()
        result["against"] = against
    result["failures"] = [{k: _json_number(v) for k, v in f.items()} for f in failures]
    result["pass"] = not failures

    if req.plot is not None or req.report is not None:
        from dvnfc_cli.score.plots import (
            missing_from_run_plot,
            plot_run,
            plot_trajectory_comparison,
            run_plot_is_empty,
        )

        if req.plot is not None and req.report is None and ape_res is None and run_plot_is_empty(run.data):
            raise InputError(
                f"--plot: {run.mcap_path} holds nothing to plot (no pose, estimate or camera tick)"
            )
        missing = missing_from_run_plot(run.data)
        if missing and not run.data.worker_truth:  # a run of ours has all of it (unless it did not start)
            result["plot_note"] = "not plotted, the log has no " + ", no ".join(missing)
        with tempfile.TemporaryDirectory(prefix="dvnfc-score-") as tmp:
            run_png = req.plot if req.plot is not None else Path(tmp) / "run.png"
            plot_run(run.data, sc, run_png)
            if req.plot is not None:
                result["plot"] = str(req.plot)
            ape_png = None
            if ref is not None and est is not None and ape_res is not None:
                # the comparison, as evo_ape --plot draws it: next to --plot (`NAME_ape.png`)
                ape_png = (
                    req.plot.with_name(f"{req.plot.stem}_ape.png")
                    if req.plot is not None
                    else Path(tmp) / "ape.png"
                )
                t_plot, p_plot = _plotted_estimate(ape_res, est, req.offset_s)
                plot_trajectory_comparison(
                    ref[0],
                    ref[1],
                    t_plot,
                    p_plot,
                    ape_png,
                    title=f"{result['against']['estimate']} against {result['against']['reference']}"
                    + _aligned(req),
                    errors=(t_plot[ape_res.idx_est], ape_res.errors_m),
                )
                if req.plot is not None:
                    result["ape_plot"] = str(ape_png)
            if req.report is not None:
                from dvnfc_cli.score.report import write_report

                plots: list[tuple[str, Path]] = [
                    (
                        "Paths (top and side views), distance to the worker, estimate error, visibility",
                        run_png,
                    )
                ]
                if ape_png is not None:
                    plots.append(("Fused estimate against the reference", ape_png))
                plots.extend(
                    (f"Golden comparison: {p.stem.removeprefix('golden-')}", p) for p in golden_plots
                )
                write_report(req.report, result, scenario=sc, plots=plots)
                result["report"] = str(req.report)
    return result


def _f(value: Any, width: int = 12) -> str:
    if value is None:
        text = "-"
    elif isinstance(value, bool):
        text = str(value).lower()
    elif isinstance(value, float):
        text = f"{value:.4g}"
    else:
        text = str(value)
    return f"{text:>{width}}"


NO_TOLERANCE_FILE = "the golden's tolerance.yaml is missing or sets no bound: the default tolerances apply"


def format_failure(f: Mapping[str, Any]) -> str:
    excess = "" if f.get("excess") is None else f", excess {_f(f['excess'], 0)}"
    return f"FAIL {f['metric']}: {_f(f.get('value'), 0)} (bound {f['bound']}{excess})"


def format_score(result: Mapping[str, Any]) -> str:
    """A readable table of a score result."""
    from dvnfc_cli.score.golden import scenario_diff_note

    lines: list[str] = []
    if result.get("kind") == "run":
        lines.append(
            f"run {result['run']}  scenario {result['scenario']}  seed {result['seed']}  "
            f"camera {result.get('camera', '?')}"
        )
        failed = {str(f["metric"]) for f in result["failures"] if f.get("check", "expect") == "expect"}
        bounds: dict[str, list[str]] = {}
        for key, bound in sorted((result.get("expect") or {}).items()):
            name, _, kind = key.rpartition("_")
            bounds.setdefault(name, []).append(f"{'>=' if kind == 'min' else '<='} {bound:g}")
        lines.append(f"  {'metric':<28} {'value':>12}  {'expect':<16} status")
        for name, value in sorted(result["metrics"].items()):
            status = "FAIL" if name in failed else ("ok" if name in bounds else "")
            lines.append(f"  {name:<28} {_f(value)}  {', '.join(bounds.get(name, [])):<16} {status}".rstrip())
        per_uav = result.get("per_uav") or {}
        if per_uav:
            lines.append("  fused estimate per UAV:     rmse (m)      max (m)  estimates")
            for uid, v in per_uav.items():
                rmse, emax, n = v["human_rmse_m"], v["human_error_max_m"], v["estimates"]
                lines.append(f"    {uid:<24} {_f(rmse)} {_f(emax)} {_f(n, 10)}")
    else:
        lines.append(f"trajectory {result['run']}")
    golden = result.get("golden")
    if golden:
        n_fail = sum(1 for f in result["failures"] if f.get("check") == "golden")
        lines.append(
            f"golden {golden['dir']}: "
            + ("within tolerance" if golden["pass"] else f"{n_fail} bound(s) exceeded")
        )
        lines.append(f"  {'trajectory':<26} {'rmse (m)':>12} {'max (m)':>12} {'missing':>8}")
        for name, dev in golden["trajectories"].items():
            lines.append(f"  {name:<26} {_f(dev['rmse_m'])} {_f(dev['max_m'])} {_f(dev['missing'], 8)}")
        if golden.get("scenario_changed"):
            lines.append(f"  {scenario_diff_note(golden.get('scenario_diff') or [])}")
        if golden.get("default_tolerances"):
            lines.append(f"  note: {NO_TOLERANCE_FILE}")
        if golden.get("camera_changed"):
            lines.append(
                f"  note: the golden was recorded with --camera {golden['camera_changed']}, this run is "
                f"{result.get('camera')}: compare runs of the same camera mode"
            )
        for p in golden.get("plots", []):
            lines.append(f"  plot {p}")
        if golden.get("plot_error"):
            lines.append(f"  note: no comparison plots: {golden['plot_error']}")
    ape = result.get("ape")
    if ape:
        ag = result["against"]
        lines.append(f"APE (translation, m) of {ag['estimate']}")
        lines.append(f"  against {ag['reference']}  (align {ag['align']}, {ape['n_matched']} pairs matched)")
        keys = ("rmse", "mean", "median", "std", "min", "max", "sse")
        lines.append("  " + " ".join(f"{k:>10}" for k in keys))
        lines.append("  " + " ".join(_f(ape[k], 10) for k in keys))
    for f in result["failures"]:
        lines.append(format_failure(f))
    for key in ("plot", "ape_plot", "report"):
        if key in result:
            lines.append(f"{key.replace('_', ' ')} {result[key]}")
    if result.get("plot_note"):
        lines.append(f"note: {result['plot_note']}")
    lines.append("PASS" if result["pass"] else "FAIL")
    return "\n".join(lines)
