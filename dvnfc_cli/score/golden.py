"""Golden directories (SPEC "Golden directories"): what a known-good version produced, and the check.

`golden/<scenario>/` holds

- `trajectories/<name>.csv`: the run resampled (linear interpolation) on a fixed 10 Hz clock
  `t = k / 10` s: `human_gt` (worker torso centre), `<uav>` (true UAV positions) and
  `<uav>_human_est` (that UAV's published fused estimate of the worker). Canonical CSV:
  header `t_s,x_m,y_m,z_m`, one row per clock sample where the trajectory is defined (inside
  its first and last sample), every float in Python's shortest round-trip repr, `\\n` endings;
- `metrics.json`: the run's metrics (summary.json names) except the wall-clock timings
  (`MACHINE_DEPENDENT_METRICS`), sorted keys, lossless floats;
- `tolerance.yaml`: the bounds a check applies (written once with the defaults below, then
  the user's to edit; `golden update` keeps an existing one);
- `provenance.json`: dvnfc version, renderer string, camera mode, seed, duration, overrides,
  platform, python, numpy, the command that made it, sha256 of the resolved scenario, and a
  free-text `note` (why / how it was recorded);
- `scenario.yaml`: the resolved scenario that ran (for reference; a check re-runs the corpus
  scenario by name, so editing a scenario file is a change that needs a `golden update`).

A check (`compare_to_golden`) resamples the new run onto the golden clock exactly as the golden
was made and reports every bound exceeded as `{"metric", "value", "bound", "excess"}` (plus
`golden`, the golden's value, and `check: "golden"`).

A golden that would check nothing is a broken golden, not a pass: `load_golden` refuses (InputError
naming the file, exit 2) a trajectory CSV with fewer than `MIN_TRAJECTORY_SAMPLES` (2) rows, a
`trajectories/` without any CSV, a `metrics.json` without metrics or with a value that is not a
number or null. A run track with fewer than 2 samples on the clock (an estimate that never
started) is therefore not written by `record_golden`: it is listed under `omitted_trajectories`
in provenance.json, and a check fails (`trajectory.<name>.present`) if the new run has that
track on more than `max(1, missing_max)` clock samples.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import os
import platform
import re
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
import yaml

from dvnfc_cli import __version__
from dvnfc_cli.core.metrics import interp_positions
from dvnfc_cli.errors import InputError
from dvnfc_cli.io import atomic, text_files
from dvnfc_cli.io.paths import why_unwritable
from dvnfc_cli.io.yaml_text import load_yaml, yaml_error_text
from dvnfc_cli.records import FloatArray
from dvnfc_cli.scenario import EST_TRACK_SUFFIX, METRIC_NAMES, dump_scenario_yaml
from dvnfc_cli.score.log_reader import LoadedRun, estimate_track, load_run
from dvnfc_cli.score.run_data import RunData
from dvnfc_cli.score.run_metrics import compute_metrics
from dvnfc_cli.signals import finalising

GOLDEN_CLOCK_HZ: Final = 10.0
TRAJECTORY_DIR: Final = "trajectories"
METRICS_FILE: Final = "metrics.json"
TOLERANCE_FILE: Final = "tolerance.yaml"
PROVENANCE_FILE: Final = "provenance.json"
SCENARIO_FILE: Final = "scenario.yaml"
CSV_HEADER: Final = "t_s,x_m,y_m,z_m"
HUMAN_TRACK: Final = "human_gt"
EST_SUFFIX: Final = EST_TRACK_SUFFIX
MIN_TRAJECTORY_SAMPLES: Final = 2
"""Fewest rows of a golden trajectory: fewer compare (next to) nothing."""
OMITTED_KEY: Final = "omitted_trajectories"
"""provenance.json: run tracks with fewer than MIN_TRAJECTORY_SAMPLES clock samples, not written."""

# -- default tolerances (written into a new golden's tolerance.yaml) ----------------------------

TRAJECTORY_TOLERANCE: Final[dict[str, dict[str, float]]] = {
    # kind -> bounds on the deviation |p_new(t) - p_golden(t)| over the golden's clock samples
    "human": {"rmse_m": 0.01, "max_m": 0.02, "missing_max": 0},
    "uav": {"rmse_m": 0.10, "max_m": 0.30, "missing_max": 0},
    "estimate": {"rmse_m": 0.10, "max_m": 0.30, "missing_max": 3},
}
"""The worker's path is scripted (it moves only when the scenario does); UAV paths and fused
estimates may drift a little across platforms (BLAS, compilers) in the closed loop; an estimate
may start or end a camera tick earlier or later (`missing_max` golden samples it may lack)."""

METRIC_TOLERANCE: Final[dict[str, dict[str, float] | None]] = {
    # allowed |new - golden| = max(abs, rel * |golden|); None: not compared (machine-dependent)
    "visibility_any": {"abs": 0.02},
    "visibility_all": {"abs": 0.05},
    "gt_visibility_any": {"abs": 0.02},
    "human_rmse_m": {"abs": 0.02, "rel": 0.1},
    "human_error_max_m": {"abs": 0.05, "rel": 0.2},
    "standoff_error_rmse_m": {"abs": 0.05, "rel": 0.1},
    "settling_time_s": {"abs": 1.0},
    "min_uav_separation_m": {"abs": 0.2},
    "min_obstacle_clearance_m": {"abs": 0.2},
    "min_human_distance_m": {"abs": 0.2},
    "collisions": {"abs": 0.0},
    "detections": {"rel": 0.02},
    "false_detections": {"abs": 2.0},
    "path_length_m": {"rel": 0.05},
    "rms_jerk_mps3": {"rel": 0.2},
    "realtime_factor": None,
    "controller_step_ms_p50": None,
    "controller_step_ms_p99": None,
}
MACHINE_DEPENDENT_METRICS: Final = ("realtime_factor", "controller_step_ms_p50", "controller_step_ms_p99")
"""Wall-clock timings: not recorded in a golden's metrics.json (re-recording the same code on the
same machine then gives the same golden, byte for byte) and never compared."""

DEFAULT_METRIC_TOLERANCE: Final[dict[str, float]] = {"abs": 0.0, "rel": 0.05}
"""For a metric the table above does not name (one added after the golden was written)."""

_TRAJ_KEYS: Final = ("rmse_m", "max_m", "missing_max")
_METRIC_KEYS: Final = ("abs", "rel")


# -- resampling ----------------------------------------------------------------------------------


def golden_clock_s(end_s: float) -> FloatArray:
    """`k / 10` s for k = 0 .. floor(end * 10) (a sample exactly at `end_s` is included)."""
    n = math.floor(end_s * GOLDEN_CLOCK_HZ + 1e-6) if end_s >= 0 else -1
    return np.arange(n + 1, dtype=np.float64) / GOLDEN_CLOCK_HZ


def _dedupe(t: FloatArray, p: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Strictly increasing stamps: of equal stamps the last sample wins; out-of-order ones dropped."""
    if t.size < 2:
        return t, p
    keep = np.ones(t.size, bool)
    keep[:-1] = np.diff(t) != 0
    t, p = t[keep], p[keep]
    mono = np.concatenate([[True], np.diff(t) > 0])
    return t[mono], p[mono]


def run_tracks(d: RunData) -> dict[str, tuple[FloatArray, FloatArray]]:
    """The raw trajectories of a run that a golden holds: name -> (t_s, p_world_m (N, 3))."""
    out: dict[str, tuple[FloatArray, FloatArray]] = {}
    ht = np.asarray(d.human_t_s, dtype=np.float64)
    out[HUMAN_TRACK] = _dedupe(ht, np.asarray(d.human_p_m, dtype=np.float64).reshape(-1, 3))
    ct = np.asarray(d.ctrl_t_s, dtype=np.float64)
    up = np.asarray(d.uav_p_m, dtype=np.float64).reshape(ct.size, len(d.uav_ids), 3)
    for k, uid in enumerate(d.uav_ids):
        out[uid] = _dedupe(ct, up[:, k, :])
    for uid in d.uav_ids:
        t, p = estimate_track(d, uid)
        out[f"{uid}{EST_SUFFIX}"] = _dedupe(t, p)
    return out


def resample(t_s: FloatArray, p_m: FloatArray, clock_s: FloatArray) -> FloatArray:
    """Linear interpolation of a track at the clock stamps; NaN outside the track's time range."""
    if t_s.size == 0:
        return np.full((clock_s.size, 3), np.nan)
    return interp_positions(clock_s, t_s, p_m)


def trajectory_kind(name: str) -> str:
    if name == HUMAN_TRACK:
        return "human"
    if name.endswith(EST_SUFFIX):
        return "estimate"
    return "uav"


# -- canonical CSV ---------------------------------------------------------------------------------


def write_csv(path: Path, t_s: FloatArray, p_m: FloatArray) -> None:
    """`t_s,x_m,y_m,z_m` rows, floats in shortest round-trip repr (lossless), '\\n' line ends."""
    lines = [CSV_HEADER]
    lines.extend(
        ",".join(repr(float(v)) for v in (ti, *pi)) for ti, pi in zip(t_s.tolist(), p_m.tolist(), strict=True)
    )
    path.write_text("\n".join(lines) + "\n", encoding="utf-8", newline="\n")


def read_csv(path: Path, *, min_samples: int = MIN_TRAJECTORY_SAMPLES) -> tuple[FloatArray, FloatArray]:
    """Read a golden trajectory CSV strictly; InputError naming the file and line, or the file
    when it has fewer than `min_samples` rows (a golden trajectory that checks nothing)."""
    try:
        text = text_files.read_text(path, max_bytes=text_files.MAX_TRAJECTORY_BYTES)
    except OSError as err:
        raise InputError(f"cannot read golden trajectory: {err.strerror or err}", path=path) from err
    except UnicodeDecodeError as err:
        raise InputError(f"cannot read golden trajectory: {text_files.not_text(err)}", path=path) from err
    lines = text.splitlines()
    if not lines or lines[0].strip() != CSV_HEADER:
        raise InputError(f"line 1: expected the header {CSV_HEADER!r}", path=path)
    rows: list[list[float]] = []
    for n, line in enumerate(lines[1:], start=2):
        if not line.strip():
            continue
        cells = line.split(",")
        if len(cells) != 4:
            raise InputError(f"line {n}: expected 4 columns, got {len(cells)}", path=path)
        try:
            row = [float(c) for c in cells]
        except ValueError:
            raise InputError(f"line {n}: not a number in {line!r}", path=path) from None
        if not all(math.isfinite(v) for v in row):
            raise InputError(f"line {n}: not finite", path=path)
        if rows and row[0] <= rows[-1][0]:
            raise InputError(f"line {n}: t_s {row[0]!r} is not after the previous row", path=path)
        rows.append(row)
    if len(rows) < min_samples:
        held = "no samples (only the header)" if not rows else f"{len(rows)} sample"
        raise InputError(
            f"golden trajectory holds {held}, at least {min_samples} are needed: a broken golden "
            "(re-record it with `dvnfc golden update`)",
            path=path,
        )
    a = np.array(rows, dtype=np.float64).reshape(-1, 4)
    return a[:, 0].copy(), a[:, 1:4].copy()


# -- tolerances ------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Tolerance:
    """Parsed tolerance.yaml: per-trajectory and per-metric bounds (None: metric skipped)."""

    trajectories: dict[str, dict[str, float]] = field(default_factory=dict)
    metrics: dict[str, dict[str, float] | None] = field(default_factory=dict)
    trajectory_default: dict[str, float] | None = None
    metric_default: dict[str, float] | None = None
    """`metrics: default:` (None with `metric_default_given`: `default: skip`)."""
    metric_default_given: bool = False

    @property
    def empty(self) -> bool:
        """No bound of its own: every check uses the built-in defaults."""
        return not (self.trajectories or self.metrics or self.trajectory_default or self.metric_default_given)

    def for_trajectory(self, name: str) -> dict[str, float]:
        base = dict(TRAJECTORY_TOLERANCE[trajectory_kind(name)])
        if self.trajectory_default is not None:
            base.update(self.trajectory_default)
        base.update(self.trajectories.get(name, {}))
        return base

    def for_metric(self, name: str) -> dict[str, float] | None:
        """The file's own bound, else its `default:`, else the built-in one (None: not compared)."""
        if name in self.metrics:
            return self.metrics[name]
        if self.metric_default_given:
            return self.metric_default
        if name in METRIC_TOLERANCE:
            return METRIC_TOLERANCE[name]
        return dict(DEFAULT_METRIC_TOLERANCE)


def default_tolerance_yaml(trajectory_names: Sequence[str], metric_names: Sequence[str]) -> str:
    """tolerance.yaml of a new golden: every trajectory and metric listed with its default bound."""
    lines = [
        "# Tolerances of this golden, applied by `dvnfc golden check` and `dvnfc score --golden`.",
        "# Edit them on purpose; `dvnfc golden update` keeps this file.",
        "#",
        "# trajectories: deviation |p_new(t) - p_golden(t)| over the golden's 10 Hz clock samples, in",
        "#   metres: rmse_m (RMS over the samples), max_m (largest), missing_max (golden samples the",
        "#   new run may lack, e.g. an estimate that starts a camera tick later).",
        "# metrics: allowed |new - golden| = max(abs, rel * |golden|); `skip` to not compare a metric.",
        "#   `default:` under either section applies to names not listed.",
        "trajectories:",
    ]
    for name in trajectory_names:
        tol = TRAJECTORY_TOLERANCE[trajectory_kind(name)]
        body = ", ".join(f"{k}: {_num(tol[k])}" for k in _TRAJ_KEYS)
        lines.append(f"  {name}: {{{body}}}")
    lines.append("metrics:")
    for name in metric_names:
        mt = METRIC_TOLERANCE.get(name, DEFAULT_METRIC_TOLERANCE)
        if mt is None:
            lines.append(f"  {name}: skip        # machine-dependent")
        else:
            lines.append(f"  {name}: {{{', '.join(f'{k}: {_num(v)}' for k, v in mt.items())}}}")
    return "\n".join(lines) + "\n"


def _num(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(float(v))


def _bounds(value: Any, keys: Sequence[str], where: str, path: Path) -> dict[str, float]:
    if not isinstance(value, dict):
        raise InputError(f"{where}: expected a mapping of {', '.join(keys)}", path=path)
    out: dict[str, float] = {}
    for k, v in value.items():
        if k not in keys:
            raise InputError(f"{where}.{k}: unknown key (known: {', '.join(keys)})", path=path)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v) or v < 0:
            raise InputError(f"{where}.{k}: must be a non-negative number, got {v!r}", path=path)
        if k == "missing_max" and v != int(v):  # a count of golden samples
            raise InputError(f"{where}.{k}: must be a whole number of samples, got {v!r}", path=path)
        out[str(k)] = float(v)
    return out


def load_tolerance(path: Path) -> Tolerance:
    """Parse tolerance.yaml strictly; a missing file means the built-in defaults."""
    if not path.exists():
        return Tolerance()
    if not path.is_file():  # a directory in its place is not "no tolerances"
        raise InputError("cannot read tolerances: not a file", path=path)
    try:
        raw = load_yaml(text_files.read_text(path, max_bytes=text_files.MAX_CONFIG_BYTES))
    except yaml.YAMLError as err:
        raise InputError(f"tolerances: {yaml_error_text(err)}", path=path) from err
    except OSError as err:
        raise InputError(f"cannot read tolerances: {err.strerror or err}", path=path) from err
    except UnicodeDecodeError as err:
        raise InputError(f"cannot read tolerances: {' '.join(str(err).split())}", path=path) from err
    if raw is None:
        return Tolerance()
    if not isinstance(raw, dict):
        raise InputError("expected a mapping with `trajectories` and `metrics`", path=path)
    for key in raw:
        if key not in ("trajectories", "metrics"):
            raise InputError(f"{key}: unknown key (known: trajectories, metrics)", path=path)
    for section in ("trajectories", "metrics"):
        if not isinstance(raw.get(section) or {}, dict):
            raise InputError(
                f"{section}: expected a mapping of names to bounds, got {type(raw[section]).__name__}",
                path=path,
            )
    for name in raw.get("metrics") or {}:
        if name != "default" and name not in METRIC_NAMES:
            close = difflib.get_close_matches(str(name), METRIC_NAMES, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else f" (known: {', '.join(METRIC_NAMES)})"
            raise InputError(f"metrics.{name}: not a metric of summary.json{hint}", path=path)
    trajs: dict[str, dict[str, float]] = {}
    traj_default: dict[str, float] | None = None
    for name, value in (raw.get("trajectories") or {}).items():
        b = _bounds(value, _TRAJ_KEYS, f"trajectories.{name}", path)
        if name == "default":
            traj_default = b
        else:
            trajs[str(name)] = b
    mets: dict[str, dict[str, float] | None] = {}
    met_default: dict[str, float] | None = None
    met_default_given = False
    for name, value in (raw.get("metrics") or {}).items():
        b2: dict[str, float] | None
        if value == "skip" or value is None:
            b2 = None
        else:
            b2 = _bounds(value, _METRIC_KEYS, f"metrics.{name}", path)
        if name == "default":
            met_default, met_default_given = b2, True
        else:
            mets[str(name)] = b2
    return Tolerance(trajs, mets, traj_default, met_default, met_default_given)


# -- provenance ------------------------------------------------------------------------------------


def renderer_string(camera: str) -> str:
    """'geometric', or the MuJoCo offscreen renderer: `mujoco <version> MUJOCO_GL=<backend>`."""
    if camera == "geometric":
        return "geometric"
    try:
        import mujoco

        version = str(mujoco.__version__)
    except ImportError:  # pragma: no cover - mujoco is a dependency
        version = "?"
    return f"mujoco {version} MUJOCO_GL={os.environ.get('MUJOCO_GL', '<unset>')}"


def provenance(
    run: LoadedRun,
    *,
    command: str,
    overrides: Sequence[str] = (),
    renderer: str | None = None,
    scenario_source: str | None = None,
    note: str = "",
) -> dict[str, Any]:
    sc = run.scenario
    camera = run.camera
    return {
        "scenario": sc.name,
        "scenario_source": scenario_source if scenario_source is not None else sc.name,
        "dvnfc_version": __version__,
        "run_dvnfc_version": run.dvnfc_version or __version__,
        "camera": camera,
        "renderer": renderer if renderer is not None else renderer_string(camera),
        "seed": sc.seed,
        "duration_s": sc.duration_s,
        "overrides": list(overrides),
        "clock_hz": GOLDEN_CLOCK_HZ,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "numpy": np.__version__,
        "libraries": library_versions(),
        "cpu": cpu_model(),
        "command": command,
        "scenario_sha256": hashlib.sha256(dump_scenario_yaml(sc).encode("utf-8")).hexdigest(),
        "note": note,
    }


def library_versions() -> dict[str, str]:
    """Versions of the libraries whose arithmetic a closed-loop run goes through."""
    from importlib import metadata

    out = {}
    for dist in ("numba", "mujoco", "scipy", "filterpy", "opencv-python-headless"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = "not installed"
    return out


def cpu_model() -> str:
    """The CPU's model name and a digest of its feature flags (Linux: /proc/cpuinfo), else what
    `platform` says. numba compiles the kernels for the CPU it runs on and numpy picks SIMD paths
    by its features, so two CPUs can differ in the last bits (docs/goldens.md); a cloud VM's model
    name can be as vague as "AMD EPYC", its flags tell two apart."""
    fields: dict[str, str] = {}
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                key = key.strip()
                if key in ("model name", "flags") and key not in fields:
                    fields[key] = value.strip()
                if len(fields) == 2:
                    break
    except OSError:
        pass
    model = fields.get("model name") or platform.processor() or platform.machine()
    flags = fields.get("flags")
    if flags is None:
        return model
    digest = hashlib.sha256(" ".join(sorted(flags.split())).encode()).hexdigest()[:12]
    return f"{model} (flags {digest})"


# -- recording -------------------------------------------------------------------------------------


def _json_text(obj: Any) -> str:
    return json.dumps(obj, indent=2, sort_keys=True, allow_nan=False) + "\n"


def _finite_or_none(metrics: Mapping[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in metrics.items():
        out[k] = None if isinstance(v, float) and not math.isfinite(v) else v
    return out


def _as_loaded(run: Path | LoadedRun) -> LoadedRun:
    return run if isinstance(run, LoadedRun) else load_run(Path(run))


def record_golden(
    run: Path | LoadedRun,
    out_dir: Path,
    *,
    command: str | None = None,
    overrides: Sequence[str] = (),
    renderer: str | None = None,
    scenario_source: str | None = None,
    note: str = "",
) -> Path:
    """Write the golden of a run (a run directory, its run.mcap, or a LoadedRun) into `out_dir`
    (`golden/<scenario>/`). Trajectories, metrics, provenance and scenario.yaml are replaced;
    an existing tolerance.yaml (the user's) and any other file of the golden are kept.

    All or nothing: the new golden is written into a staging copy next to `out_dir`, then put in
    its place with two renames (`io.atomic.replacing_dir`) while Ctrl-C and SIGTERM wait
    (`signals.finalising`), so an interrupt or a full disk leaves the old golden as it was, never
    a mix of two recordings.
    Returns `out_dir`."""
    loaded = _as_loaded(run)
    out = Path(out_dir)
    check_golden_writable(out)
    try:
        # a Ctrl-C waits for the swap, then stops the update; three at once leave the old golden
        with finalising(then_stop=True), atomic.replacing_dir(out) as staging:
            _write_golden(loaded, staging, command, overrides, renderer, scenario_source, note)
    except OSError as err:
        raise InputError(f"cannot write the golden: {why_unwritable(out, err)}", path=out) from err
    return out


def check_golden_writable(out: Path) -> None:
    """InputError unless the golden `out` (which may not exist yet) can be (re)written: the
    directory it goes in (for the staging copy and the renames), and an existing golden's files
    too (a golden made read-only on purpose is left as it is); and its tolerance.yaml, which an
    update keeps, must read (a typo in it would be kept, and fail the next check)."""
    out = Path(out)
    load_tolerance(out / TOLERANCE_FILE)
    where = next((p for p in out.parents if p.exists()), Path("."))  # what mkdir or the renames need
    if not os.access(where, os.W_OK):
        raise InputError(f"cannot write the golden: {where} is not writable", path=out)
    if out.is_dir():
        for p in (out, *out.rglob("*")):
            if not p.is_symlink() and not os.access(p, os.W_OK):
                raise InputError(f"cannot write the golden: {p} is read-only", path=out)


def _write_golden(
    loaded: LoadedRun,
    out: Path,
    command: str | None,
    overrides: Sequence[str],
    renderer: str | None,
    scenario_source: str | None,
    note: str,
) -> None:
    """The golden's files, written into `out` (a copy of the old golden, or empty)."""
    clock = golden_clock_s(loaded.data.sim_s if loaded.data.sim_s > 0 else loaded.scenario.duration_s)
    tracks = run_tracks(loaded.data)
    traj_dir = out / TRAJECTORY_DIR
    traj_dir.mkdir(parents=True, exist_ok=True)
    sampled: dict[str, tuple[FloatArray, FloatArray]] = {}
    omitted: list[str] = []
    for name, (t, p) in tracks.items():
        q = resample(t, p, clock)
        ok = np.all(np.isfinite(q), axis=1)
        if int(ok.sum()) < MIN_TRAJECTORY_SAMPLES:
            omitted.append(name)  # nothing to compare: recorded as absent (provenance.json)
        else:
            sampled[name] = (clock[ok], q[ok])
    for old in traj_dir.glob("*.csv"):
        if old.stem not in sampled:
            old.unlink()
    for name, (tc, qc) in sampled.items():
        write_csv(traj_dir / f"{name}.csv", tc, qc)
    metrics = {
        k: v
        for k, v in _finite_or_none(compute_metrics(loaded.data)).items()
        if k not in MACHINE_DEPENDENT_METRICS
    }
    (out / METRICS_FILE).write_text(_json_text(metrics), encoding="utf-8")
    cmd = command if command is not None else f"record_golden({loaded.run_dir})"
    prov = provenance(
        loaded,
        command=cmd,
        overrides=overrides,
        renderer=renderer,
        scenario_source=scenario_source,
        note=note,
    )
    if omitted:
        prov[OMITTED_KEY] = omitted
    (out / PROVENANCE_FILE).write_text(_json_text(prov), encoding="utf-8")
    (out / SCENARIO_FILE).write_text(dump_scenario_yaml(loaded.scenario), encoding="utf-8")
    tol = out / TOLERANCE_FILE
    if not tol.exists():
        tol.write_text(default_tolerance_yaml(list(sampled), sorted(metrics)), encoding="utf-8")


# -- reading and checking --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Golden:
    path: Path
    trajectories: dict[str, tuple[FloatArray, FloatArray]]
    metrics: dict[str, Any]
    tolerance: Tolerance
    provenance: dict[str, Any]
    default_tolerances: bool = False
    """True when the golden's tolerance.yaml is missing or sets no bound (the built-in defaults
    apply: said, not silent)."""

    @property
    def scenario(self) -> str:
        return str(self.provenance.get("scenario", self.path.name))

    @property
    def omitted(self) -> list[str]:
        """Run tracks the golden recorded as absent (fewer than 2 clock samples)."""
        return [str(n) for n in self.provenance.get(OMITTED_KEY, [])]


def is_golden_dir(path: Path) -> bool:
    return (Path(path) / METRICS_FILE).is_file() and (Path(path) / TRAJECTORY_DIR).is_dir()


class _RepeatedKey(ValueError):
    def __init__(self, key: str) -> None:
        super().__init__(key)
        self.key = key


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    keys = [k for k, _ in pairs]
    if len(set(keys)) != len(keys):
        raise _RepeatedKey(next(k for k in keys if keys.count(k) > 1))
    return dict(pairs)


def _repeated_key_text(text: str, key: str) -> str:
    """`duplicate key 'K' at line L, column C` (where it is given again, if it can be told)."""
    where = ""
    found = [m.start() for m in re.finditer(re.escape(json.dumps(key)) + r"\s*:", text)]
    if len(found) > 1:
        at = found[1]
        line = text.count("\n", 0, at) + 1
        where = f" at line {line}, column {at - (text.rfind(chr(10), 0, at) + 1) + 1}"
    return f"duplicate key {key!r}{where} (the last one would silently win)"


def read_json_object(path: Path) -> dict[str, Any]:
    """A golden's JSON file (metrics.json, provenance.json) as a dict, {} if it does not exist;
    InputError naming it if it cannot be read, is not one JSON object, or repeats a key."""
    try:
        text = text_files.read_text(Path(path), max_bytes=text_files.MAX_CONFIG_BYTES)
        doc = json.loads(text, object_pairs_hook=_unique_keys)
    except FileNotFoundError:
        return {}
    except _RepeatedKey as err:
        raise InputError(f"cannot read: {_repeated_key_text(text, err.key)}", path=path) from err
    except (OSError, UnicodeDecodeError, ValueError) as err:  # JSONDecodeError is a ValueError
        raise InputError(f"cannot read: {err}", path=path) from err
    if not isinstance(doc, dict):
        raise InputError("expected a JSON object", path=path)
    return doc


def load_golden(path: Path) -> Golden:
    """Read a golden directory; InputError naming the file for anything missing or malformed."""
    g = Path(path)
    if not g.is_dir():
        raise InputError("no such golden directory", path=g)
    if not is_golden_dir(g):
        missing = [
            n
            for n, ok in (
                (METRICS_FILE, (g / METRICS_FILE).is_file()),
                (f"{TRAJECTORY_DIR}/", (g / TRAJECTORY_DIR).is_dir()),
            )
            if not ok
        ]
        raise InputError(
            f"not a golden directory: it has no {' and no '.join(missing)} (a golden has {METRICS_FILE} "
            f"and {TRAJECTORY_DIR}/)",
            path=g,
        )

    csvs = sorted((g / TRAJECTORY_DIR).glob("*.csv"))
    if not csvs:
        raise InputError(
            "no trajectory CSV files: a golden that checks no trajectory", path=g / TRAJECTORY_DIR
        )
    trajs = {f.stem: read_csv(f) for f in csvs}
    metrics = read_json_object(g / METRICS_FILE)
    metrics_file = g / METRICS_FILE
    if not metrics:
        raise InputError("holds no metrics: a golden that checks no metric", path=metrics_file)
    for name, value in metrics.items():
        if value is not None and (
            isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value)
        ):
            raise InputError(
                f"{name}: expected a finite number or null, got {json.dumps(value)}", path=metrics_file
            )
    prov = read_json_object(g / PROVENANCE_FILE)
    omitted = prov.get(OMITTED_KEY, [])
    if not isinstance(omitted, list) or not all(isinstance(n, str) for n in omitted):
        raise InputError(f"{OMITTED_KEY}: expected a list of trajectory names", path=g / PROVENANCE_FILE)
    _check_coverage(g, trajs, prov)
    tolerance = load_tolerance(g / TOLERANCE_FILE)
    unknown = sorted(set(tolerance.trajectories) - set(trajs) - set(omitted))
    if unknown:  # a misspelt name: its bounds would apply to nothing, and the real one get defaults
        close = difflib.get_close_matches(unknown[0], sorted(trajs), n=1)
        hint = f"did you mean {close[0]!r}?" if close else f"it has {', '.join(sorted(trajs))}"
        raise InputError(
            f"trajectories.{unknown[0]}: the golden has no {TRAJECTORY_DIR}/{unknown[0]}.csv "
            f"(a misspelt name, {hint}; or the file is gone)",
            path=g / TOLERANCE_FILE,
        )
    return Golden(
        path=g,
        trajectories=trajs,
        metrics=metrics,
        tolerance=tolerance,
        provenance=prov,
        default_tolerances=tolerance.empty,  # no tolerance.yaml, or one that sets nothing
    )


def _check_coverage(g: Path, trajs: dict[str, tuple[FloatArray, FloatArray]], prov: dict[str, Any]) -> None:
    """The worker's and the UAVs' tracks span one and the same run, from its start to its end (a
    UAV that failed still has a position): one cut at a row boundary would read as a shorter run
    that checks nothing after it. Estimates may start late or end early (none yet, or lost)."""
    clock = prov.get("clock_hz", GOLDEN_CLOCK_HZ)
    if (
        isinstance(clock, bool)
        or not isinstance(clock, int | float)
        or not (math.isfinite(clock) and clock > 0)
    ):
        clock = GOLDEN_CLOCK_HZ
    slack_s = 1.5 / clock
    spans = {
        n: (float(t[0]), float(t[-1])) for n, (t, _p) in trajs.items() if not n.endswith(EST_TRACK_SUFFIX)
    }
    if not spans:
        return
    end_s = max(e for _s, e in spans.values())
    for name, (first, last) in sorted(spans.items()):
        if first > slack_s or last < end_s - slack_s:
            longest = max(spans, key=lambda n: spans[n][1])
            raise InputError(
                f"spans {first:g}..{last:g} s, the golden's run 0..{end_s:g} s ({longest}.csv): "
                "cut short, or from another run",
                path=g / TRAJECTORY_DIR / f"{name}.csv",
            )


def find_golden_dir(path: Path, scenario: str) -> Path:
    """`path` itself if it is a golden directory, else `path/<scenario>` (the golden root)."""
    p = Path(path)
    if is_golden_dir(p):
        return p
    if is_golden_dir(p / scenario):
        return p / scenario
    if not p.exists():
        raise InputError("no such golden directory", path=p)
    if not p.is_dir():
        raise InputError("is a file, not a golden directory (golden/<scenario>/ or the golden root)", path=p)
    raise InputError(f"not a golden directory, and no golden for {scenario!r} in it", path=p)


@dataclass
class GoldenCheck:
    golden: Golden
    failures: list[dict[str, Any]]
    deviations: dict[str, dict[str, float | int | None]]
    """Per trajectory: rmse_m, max_m, missing (golden samples the new run lacks), samples."""
    plots: list[Path] = field(default_factory=list)
    scenario_changed: bool = False
    scenario_diff: list[str] = field(default_factory=list)
    """What differs between the golden's resolved scenario and the run's, one `key: golden ->
    run` per leaf (both read with this version's defaults, so a key added since is no difference)."""
    camera_changed: str | None = None
    """The golden's camera mode when the run's differs (a rendered run against a geometric
    golden fails most bounds for that reason alone), else None."""
    plot_error: str | None = None
    """Why the comparison plots could not be written (`compare_to_golden(soft_plots=True)`)."""

    @property
    def passed(self) -> bool:
        return not self.failures


def scenario_differences(golden_yaml: Path, scenario: Any) -> list[str] | None:
    """`key.path: golden -> run` for every leaf where the golden's recorded scenario and `scenario`
    differ, both resolved with this version's defaults; None when the golden has no readable
    scenario.yaml."""
    from dvnfc_cli.errors import DvnfcError
    from dvnfc_cli.scenario import load_scenario, scenario_to_dict

    try:
        recorded = load_scenario(golden_yaml)
    except (DvnfcError, OSError):
        return None
    a, b = _leaves(scenario_to_dict(recorded)), _leaves(scenario_to_dict(scenario))
    return [
        f"{k}: {_shown(a.get(k))} -> {_shown(b.get(k))}"
        for k in sorted(set(a) | set(b))
        if a.get(k) != b.get(k)
    ]


def _shown(value: Any, width: int = 40) -> str:
    """A leaf for a one-line note: JSON, a long one cut to `width` characters with an ellipsis."""
    text = json.dumps(value)
    return text if len(text) <= width else text[: width - 1] + "\u2026"


def scenario_diff_note(diff: Sequence[str], *, limit: int = 4) -> str:
    """`note: the resolved scenario differs from the golden's: seed: 0 -> 1; ... (and 3 more)`."""
    shown = "; ".join(diff[:limit]) + (f" (and {len(diff) - limit} more)" if len(diff) > limit else "")
    return f"note: the resolved scenario differs from the golden's: {shown}"


def _leaves(value: Any, prefix: str = "") -> dict[str, Any]:
    """A scenario dict flattened to `a.b[2].c` -> leaf value (lists of numbers stay whole)."""
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for k, v in value.items():
            out.update(_leaves(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(value, list | tuple) and any(isinstance(v, dict | list | tuple) for v in value):
        out = {}
        for i, v in enumerate(value):
            out.update(_leaves(v, f"{prefix}[{i}]"))
        return out
    return {prefix: list(value) if isinstance(value, tuple) else value}


def _failure(metric: str, value: Any, bound: str, excess: float | None, golden: Any) -> dict[str, Any]:
    return {
        "metric": metric,
        "value": value,
        "bound": bound,
        "excess": excess,
        "golden": golden,
        "check": "golden",
    }


def _compare_metric(name: str, golden: Any, new: Any, tol: dict[str, float]) -> dict[str, Any] | None:
    if golden is None or new is None:
        if golden is None and new is None:
            return None
        return _failure(name, new, f"golden {golden!r}", None, golden)
    g, v = float(golden), float(new)
    allowed = max(tol.get("abs", 0.0), tol.get("rel", 0.0) * abs(g))
    dev = abs(v - g)
    if dev > allowed:
        return _failure(name, new, f"{g:.6g} \u00b1 {allowed:.6g}", dev - allowed, golden)
    return None


def compare_to_golden(
    run: Path | LoadedRun,
    golden_dir: Path | Golden,
    *,
    plot_dir: Path | None = None,
    soft_plots: bool = False,
) -> GoldenCheck:
    """Check a run against a golden (a directory, or one `load_golden` read): every trajectory
    on the golden's clock and every metric.

    With `plot_dir` and at least one failure, writes `golden-<trajectory>.png` (expected, actual
    and their difference) there for each trajectory that failed, or for every trajectory when
    only metrics failed. A plot that cannot be written raises InputError, or with `soft_plots`
    is recorded in `plot_error` (the comparison's result stands: `score --golden` on a
    read-only run directory still reports the regression and exits 1).
    """
    golden = golden_dir if isinstance(golden_dir, Golden) else load_golden(golden_dir)
    loaded = _as_loaded(run)
    if golden.scenario != loaded.scenario.name:
        raise InputError(
            f"golden is for scenario {golden.scenario!r}, the run is {loaded.scenario.name!r}",
            path=golden.path,
        )
    tracks = run_tracks(loaded.data)
    failures: list[dict[str, Any]] = []
    deviations: dict[str, dict[str, float | int | None]] = {}
    failed_tracks: list[str] = []
    for name, (tg, pg) in golden.trajectories.items():
        tol = golden.tolerance.for_trajectory(name)
        if name not in tracks:
            failures.append(_failure(f"trajectory.{name}", None, "present in the run", None, len(tg)))
            failed_tracks.append(name)
            continue
        t, p = tracks[name]
        q = resample(t, p, tg)
        have = np.all(np.isfinite(q), axis=1)
        missing = int((~have).sum())
        dev = np.linalg.norm(q[have] - pg[have], axis=1)
        rmse = float(np.sqrt(np.mean(dev**2))) if dev.size else None
        dmax = float(dev.max()) if dev.size else None
        deviations[name] = {"rmse_m": rmse, "max_m": dmax, "missing": missing, "samples": int(tg.size)}
        before = len(failures)
        if missing > tol["missing_max"]:
            failures.append(
                _failure(
                    f"trajectory.{name}.missing",
                    missing,
                    f"<= {int(tol['missing_max'])} of {tg.size} samples",
                    float(missing - tol["missing_max"]),
                    0,
                )
            )
        if rmse is not None and rmse > tol["rmse_m"]:
            failures.append(
                _failure(
                    f"trajectory.{name}.rmse_m", rmse, f"<= {tol['rmse_m']:g}", rmse - tol["rmse_m"], 0.0
                )
            )
        if dmax is not None and dmax > tol["max_m"]:
            failures.append(
                _failure(f"trajectory.{name}.max_m", dmax, f"<= {tol['max_m']:g}", dmax - tol["max_m"], 0.0)
            )
        if len(failures) > before:
            failed_tracks.append(name)
    for name in sorted(set(tracks) - set(golden.trajectories) - set(golden.omitted)):
        # a track the golden neither holds nor recorded as absent: its CSV is gone (or the run
        # has a UAV more), and skipping it would let a regression there pass unseen
        failures.append(
            _failure(
                f"trajectory.{name}",
                None,
                f"present in the golden (the run has it; the golden has no {TRAJECTORY_DIR}/{name}.csv)",
                None,
                None,
            )
        )
    if golden.omitted:
        clock = golden_clock_s(loaded.data.sim_s if loaded.data.sim_s > 0 else loaded.scenario.duration_s)
        for name in golden.omitted:
            if name not in tracks or name in golden.trajectories:
                continue
            n = int(np.all(np.isfinite(resample(*tracks[name], clock)), axis=1).sum())
            allowed = max(1, int(golden.tolerance.for_trajectory(name)["missing_max"]))
            if n > allowed:
                failures.append(
                    _failure(
                        f"trajectory.{name}.present",
                        n,
                        f"<= {allowed} samples (the golden has none)",
                        float(n - allowed),
                        0,
                    )
                )
    metrics = compute_metrics(loaded.data)
    for name in sorted(golden.metrics):
        mtol = golden.tolerance.for_metric(name)
        if mtol is None:
            continue
        if name not in metrics:
            failures.append(_failure(name, None, "present in the run's metrics", None, golden.metrics[name]))
            continue
        f = _compare_metric(name, golden.metrics[name], metrics[name], mtol)
        if f is not None:
            failures.append(f)
    diff = scenario_differences(golden.path / "scenario.yaml", loaded.scenario)
    if diff is None:  # no readable scenario.yaml in the golden: its digest says whether it changed
        sha = hashlib.sha256(dump_scenario_yaml(loaded.scenario).encode("utf-8")).hexdigest()
        changed = (
            bool(golden.provenance.get("scenario_sha256")) and golden.provenance["scenario_sha256"] != sha
        )
        diff = ["(the golden has no scenario.yaml to tell what)"] if changed else []
    golden_camera = golden.provenance.get("camera")
    camera_changed = (
        str(golden_camera) if isinstance(golden_camera, str) and golden_camera != loaded.camera else None
    )
    check = GoldenCheck(
        golden,
        failures,
        deviations,
        scenario_changed=bool(diff),
        camera_changed=camera_changed,
        scenario_diff=diff,
    )
    if failures and plot_dir is not None:
        names = failed_tracks or [n for n in golden.trajectories if n in tracks]
        try:
            check.plots = write_comparison_plots(golden, tracks, names, Path(plot_dir), loaded.data.sim_s)
        except InputError as err:
            if not soft_plots:
                raise
            check.plot_error = str(err)
    return check


def check_golden(
    run: Path | LoadedRun, golden_dir: Path, *, plot_dir: Path | None = None
) -> list[dict[str, Any]]:
    """Every bound of the golden the run exceeds (empty: the run matches its golden)."""
    return compare_to_golden(run, golden_dir, plot_dir=plot_dir).failures


def write_comparison_plots(
    golden: Golden,
    tracks: Mapping[str, tuple[FloatArray, FloatArray]],
    names: Sequence[str],
    out_dir: Path,
    end_s: float,
) -> list[Path]:
    """`golden-<name>.png` per trajectory: golden (expected) vs the run on the golden clock (actual)."""
    from dvnfc_cli.score.plots import plot_trajectory_comparison

    clock = golden_clock_s(end_s)
    written: list[Path] = []
    for name in names:
        tg, pg = golden.trajectories[name]
        t, p = tracks.get(name, (np.zeros(0), np.zeros((0, 3))))
        q = resample(t, p, clock)
        ok = np.all(np.isfinite(q), axis=1)
        written.append(
            plot_trajectory_comparison(
                tg,
                pg,
                clock[ok],
                q[ok],
                out_dir / f"golden-{name}.png",
                title=f"{golden.scenario}: {name} against the golden ({golden.path})",
                labels=("expected", "actual"),
                bounds_m={k: v for k, v in golden.tolerance.for_trajectory(name).items() if k.endswith("_m")},
            )
        )
    return written


def scenario_of_golden(golden_dir: Path) -> str:
    """The scenario name a golden directory was recorded for."""
    name = read_json_object(Path(golden_dir) / PROVENANCE_FILE).get("scenario")
    return name if isinstance(name, str) else Path(golden_dir).name


def list_goldens(root: Path) -> list[Path]:
    """Golden directories under `root` (one level), sorted by name."""
    r = Path(root)
    if not r.is_dir():
        return []
    # hidden directories are not goldens: `.NAME.new-PID` / `.NAME.old-PID` are an update's copies
    # (io.atomic.replacing_dir)
    return sorted(p for p in r.iterdir() if p.is_dir() and not p.name.startswith(".") and is_golden_dir(p))


def python_command() -> str:
    """How this process was started (for provenance): `dvnfc ...` arguments as typed."""
    argv = list(sys.argv)
    if argv and Path(argv[0]).name in ("dvnfc", "__main__.py", "cli.py"):
        argv[0] = "dvnfc"
    return " ".join(argv)


__all__ = [
    "GOLDEN_CLOCK_HZ",
    "Golden",
    "GoldenCheck",
    "Tolerance",
    "check_golden",
    "compare_to_golden",
    "default_tolerance_yaml",
    "find_golden_dir",
    "golden_clock_s",
    "list_goldens",
    "load_golden",
    "load_tolerance",
    "record_golden",
    "run_tracks",
]
