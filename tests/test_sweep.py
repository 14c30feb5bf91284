"""`dvnfc sweep`: option parsing, validation before anything runs, the CSVs (SPEC columns, row order,
aggregates), failures recorded without stopping the sweep, and resuming into the same --out."""

from __future__ import annotations

import json
import math
import re
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from sweep_cli import FAST, GRID, invoke, read_csv

from dvnfc_cli.errors import InputError
from dvnfc_cli.scenario import METRIC_NAMES, default_scenario_path
from dvnfc_cli.sweep.plan import build_jobs, parse_grid, parse_seeds, split_values
from dvnfc_cli.sweep.tables import ConfigStats, higher_is_better, parse_rank_by, rank
from dvnfc_cli.sweep.worker import JOB_FILE, load_done, run_job

# --- parsing -----------------------------------------------------------------------------------


def test_seeds_are_half_open_ranges_or_single_seeds() -> None:
    assert parse_seeds("0:50") == tuple(range(50))
    assert parse_seeds("3") == (3,)
    assert parse_seeds("2:4, 10") == (2, 3, 10)
    for bad in ("5:5", "4:1", "-1", "a", "1:2:3", "", "0:3,2"):
        with pytest.raises(InputError, match="--seeds"):
            parse_seeds(bad)


def test_grid_values_split_outside_brackets_and_bad_grids_are_refused() -> None:
    assert split_values("1e-5, 1e-4,1e-3") == ["1e-5", "1e-4", "1e-3"]
    assert split_values("[1, 2, 0.2],[3, 4, 0.2]") == ["[1, 2, 0.2]", "[3, 4, 0.2]"]
    assert split_values("'a,b',c") == ["'a,b'", "c"]
    axes = parse_grid(["controller.lambda3=1e-5,1e-4", "controller.standoff_m=5"])
    assert [(a.key, a.values) for a in axes] == [
        ("controller.lambda3", ("1e-5", "1e-4")),
        ("controller.standoff_m", ("5",)),
    ]
    for bad, why in (
        (["controller.lambda3"], "expects"),
        (["controller.lambda3=1,,2"], "empty value"),
        (["controller.lambda3=1,1"], "twice"),
        (["seed=1,2"], "--seeds"),
        (["a.b=1", "a.b=2"], "given twice"),
    ):
        with pytest.raises(InputError, match=why):
            parse_grid(bad)
    with pytest.raises(InputError, match="also given with --set"):
        parse_grid(["controller.lambda1=1,2"], overrides=["controller.lambda1=3"])
    # a part or a parent of a grid key: one of them would undo the other without a word
    for key, over in (
        ("uavs[0].start_m", "uavs[0].start_m[2]=1"),
        ("controller.standoff_m", "controller={}"),
    ):
        with pytest.raises(InputError, match=rf"--set {re.escape(over.partition('=')[0])} sets it or a part"):
            parse_grid([f"{key}=4,5"], overrides=[over])
    # the same between two grids, in either order: the later axis would undo the earlier
    first, second = "uavs[0].start_m[0]=-6", "uavs[0].start_m=[1,2,3],[4,5,6]"
    for items in ([first, second], [second, first]):
        with pytest.raises(InputError, match=r"--grid uavs\[0\]\.start_m(\[0\])? sets it or a part"):
            parse_grid(items)


def test_outputs_and_cluster_are_checked_before_anything_is_written(tmp_path: Path) -> None:
    """A sweep table that cannot be written, or a Ray address nobody listens on: exit 2, one
    line, before any job runs and before sweep.json is touched."""
    from typer.testing import CliRunner

    from dvnfc_cli.cli import app

    out = tmp_path / "sw"
    (out / "results.csv").mkdir(parents=True)
    (out / "sweep.json").write_text("{}")  # a sweep's directory, whose results.csv went wrong
    args = ["sweep", "tower_inspection", "--camera", "geometric", "--duration", "1", "--seeds", "0"]
    result = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert result.exit_code == 2
    assert "results.csv: cannot write the sweep results: Is a directory" in result.stderr
    assert sorted(p.name for p in out.iterdir()) == ["results.csv", "sweep.json"]  # no run
    assert (out / "sweep.json").read_text() == "{}"
    # someone else's results.csv (no sweep.json beside it) is refused, not written over
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "results.csv").write_text("my,own,data\n")
    result = CliRunner().invoke(app, [*args, "--out", str(mine)])
    assert result.exit_code == 2 and "holds results.csv but no sweep.json" in result.stderr
    assert [p.name for p in mine.iterdir()] == ["results.csv"]
    assert (mine / "results.csv").read_text() == "my,own,data\n"
    pytest.importorskip("ray")
    (out / "results.csv").rmdir()
    result = CliRunner().invoke(
        app, [*args, "--executor", "ray", "--ray-address", "127.0.0.1:1", "--out", str(out)]
    )
    assert result.exit_code == 2 and "cannot reach a Ray cluster there" in result.stderr
    assert (out / "sweep.json").read_text() == "{}"


def test_rank_sign_rule() -> None:
    for m in ("visibility_any", "gt_visibility_any", "min_uav_separation_m", "detections", "pass_rate"):
        assert higher_is_better(m), m
    for m in ("human_rmse_m", "human_error_max_m", "settling_time_s", "collisions", "false_detections"):
        assert not higher_is_better(m), m
    assert parse_rank_by("human_rmse_m:max") == ("human_rmse_m", True)
    with pytest.raises(InputError, match="did you mean 'human_rmse_m'"):
        parse_rank_by("human_rmse")


def _stats(config: str, index: int, mean: float | None, passed: int) -> ConfigStats:
    stats = {"human_rmse_m": None if mean is None else (mean, 0.0, mean, mean)}
    return ConfigStats("s", config, index, (("k", index),), 2, 0, passed, stats)


def test_rank_orders_by_mean_with_the_metric_sign_and_puts_missing_values_last() -> None:
    groups = [_stats("a", 0, 0.3, 2), _stats("b", 1, None, 2), _stats("c", 2, 0.1, 0), _stats("d", 3, 0.3, 1)]
    low = rank(groups, "human_rmse_m", higher=False)
    assert [b["config"] for b in low] == ["c", "a", "d", "b"]  # a ties d: the higher pass rate first
    high = rank(groups, "human_rmse_m", higher=True, top=2)
    assert [b["config"] for b in high] == ["a", "d"]
    assert [b["config"] for b in rank(groups, "pass_rate", higher=True)] == ["a", "b", "d", "c"]


# --- validation before anything runs -------------------------------------------------------------


def test_bad_grid_key_exits_2_naming_it_and_runs_nothing(tmp_path: Path) -> None:
    out = tmp_path / "sw"
    code, _, err = invoke(
        "tower_inspection", "--grid", "controller.lamda3=1e-5,1e-4", *FAST, "--out", str(out)
    )
    assert code == 2
    assert "controller.lamda3" in err and "from --grid" in err and "lambda3" in err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (out / "runs").exists()


def test_one_bad_grid_value_stops_the_sweep_before_any_job(tmp_path: Path) -> None:
    out = tmp_path / "sw"
    code, _, err = invoke(
        "tower_inspection", "--grid", "controller.standoff_m=5,-1", *FAST, "--out", str(out)
    )
    assert code == 2 and "controller.standoff_m: must be > 0" in err
    assert not (out / "runs").exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (("--seeds", "4:2"), "--seeds"),
        (("--rank-by", "visibility"), "--rank-by"),
        (("--workers", "0"), "--workers"),
        (("--timeout-s", "0"), "--timeout-s"),
        (("--ray-address", "127.0.0.1:1"), "--ray-address needs --executor ray"),
        (("--grid", "controller.lambda3=1,0.1e1"), "same run"),
    ],
)
def test_bad_options_exit_2(tmp_path: Path, args: tuple[str, ...], needle: str) -> None:
    code, _, err = invoke("tower_inspection", *FAST, *args, "--out", str(tmp_path / "sw"))
    assert code == 2 and needle in err, err


def test_ray_executor_without_ray_says_how_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    code, _, err = invoke("tower_inspection", *FAST, "--executor", "ray", "--out", str(tmp_path / "sw"))
    assert code == 2
    assert "the ray executor needs Ray: pip install 'dvnfc[cluster]'" in err
    assert not (tmp_path / "sw").exists()  # refused before the sweep's directory is made


def test_jobs_are_keyed_by_the_resolved_scenario(tmp_path: Path) -> None:
    def jobs(*grid: str, camera: str = "geometric", duration: float = 3.0) -> list[Any]:
        return build_jobs(
            ["tower_inspection"],
            seeds=[0, 1],
            grid=parse_grid(list(grid)),
            overrides=(),
            camera=camera,
            images="none",
            duration_s=duration,
            timeout_s=None,
            out_dir=tmp_path,
        )

    a = jobs("controller.lambda3=1e-4,1e-3")
    assert [(j.seed, j.grid) for j in a] == [
        (0, (("controller.lambda3", 1e-4),)),
        (1, (("controller.lambda3", 1e-4),)),
        (0, (("controller.lambda3", 1e-3),)),
        (1, (("controller.lambda3", 1e-3),)),
    ]
    assert len({j.key for j in a}) == 4 and len({j.config for j in a}) == 2
    assert a[0].rel_dir == f"runs/tower_inspection/{a[0].config}/seed-0"
    # the same value written differently is the same job; camera and duration change the key
    assert [j.key for j in jobs("controller.lambda3=0.0001")] == [j.key for j in a[:2]]
    assert jobs("controller.lambda3=1e-4", camera="rendered")[0].key != a[0].key
    assert jobs("controller.lambda3=1e-4", duration=4.0)[0].key != a[0].key


def test_a_failing_job_is_recorded_not_raised(tmp_path: Path) -> None:
    (job,) = build_jobs(
        ["tower_inspection"],
        seeds=[0],
        grid=(),
        overrides=(),
        camera="geometric",
        images="none",
        duration_s=3.0,
        timeout_s=0.05,
        out_dir=tmp_path,
    )
    result = run_job(job.spec)
    assert result.metrics is None and not result.passed
    assert result.error is not None and "timed out after 0.05 s" in result.error
    run_dir = tmp_path / job.rel_dir
    assert not (run_dir / JOB_FILE).exists() and load_done(run_dir, job.key) is None
    assert "JobTimeout" in (run_dir / "error.txt").read_text()


def test_a_job_runs_from_its_resolved_text_and_its_log_names_the_drivers_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No scenario file is written for a job (a worker a stopped sweep kills left its temporary
    copy behind), and the log's scenario.source is the file the driver resolved, the same on
    every worker."""
    (job,) = build_jobs(
        ["tower_inspection"],
        seeds=[3],
        grid=(),
        overrides=(),
        camera="geometric",
        images="none",
        duration_s=0.5,
        timeout_s=None,
        out_dir=tmp_path / "sw",
    )
    scratch = tmp_path / "scratch"
    scratch.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(scratch))
    result = run_job(job.spec)
    assert result.error is None, result.error
    assert list(scratch.iterdir()) == []
    with (tmp_path / "sw" / job.rel_dir / "run.mcap").open("rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    assert meta["scenario"]["source"] == str(default_scenario_path().resolve())
    assert meta["run"]["seed"] == "3"


# --- a real sweep ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def sweep_dir(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """2 configurations x 2 seeds, 2 workers; the run directory of one job is blocked by a file."""
    out = tmp_path_factory.mktemp("sweep") / "sw"
    (blocked,) = [
        j
        for j in build_jobs(
            ["tower_inspection"],
            seeds=[0, 1],
            grid=parse_grid(["controller.standoff_m=4.0,6.0"]),
            overrides=["sim.approach_s=1.0"],
            camera="geometric",
            images="none",
            duration_s=3.0,
            timeout_s=None,
            out_dir=out,
        )
        if j.seed == 1 and j.config_index == 1
    ]
    (out / blocked.rel_dir).parent.mkdir(parents=True)
    (out / blocked.rel_dir).write_text("not a directory")
    code, stdout, err = invoke(
        "tower_inspection", "--seeds", "0:2", *GRID, *FAST, "--out", str(out), "--json"
    )
    assert code == 1, err  # a job failed
    return out, json.loads(stdout)


def test_results_csv_has_the_spec_columns_and_one_row_per_job(sweep_dir: tuple[Path, dict[str, Any]]) -> None:
    out, report = sweep_dir
    assert (report["jobs"], report["skipped"], report["ran"], report["failed"]) == (4, 0, 4, 1)
    assert report["results"] == str(out / "results.csv") and report["summary"] == str(out / "summary.csv")
    header, rows = read_csv(out / "results.csv")
    spec = ["scenario", "seed", "controller.standoff_m", *METRIC_NAMES, "pass"]
    assert header[: len(spec)] == spec
    assert header[len(spec) :] == ["error", "config", "run_dir"]
    # row order: scenario, configuration (grid order), seed
    assert [(r["controller.standoff_m"], r["seed"]) for r in rows] == [
        ("4.0", "0"),
        ("4.0", "1"),
        ("6.0", "0"),
        ("6.0", "1"),
    ]
    failed = rows[3]
    assert failed["pass"] == "false" and "FileExistsError" in failed["error"]
    assert all(failed[m] == "" for m in METRIC_NAMES)
    for row in rows[:3]:
        assert row["error"] == ""
        summary = json.loads((out / row["run_dir"] / "summary.json").read_text())
        assert set(summary["metrics"]) == set(METRIC_NAMES)  # every metric name of summary.json
        assert summary["seed"] == int(row["seed"]) and summary["images"] == "none"
        for m in METRIC_NAMES:
            value = summary["metrics"][m]
            assert row[m] == ("" if value is None else repr(value)), m  # floats written with repr
        assert row["pass"] == ("true" if summary["pass"] else "false")
        assert json.loads((out / row["run_dir"] / JOB_FILE).read_text())["config"] == row["config"]
    # the standoff matters: the standoff error differs between the two configurations
    assert float(rows[0]["standoff_error_rmse_m"]) != float(rows[2]["standoff_error_rmse_m"])


def test_summary_csv_aggregates_each_configuration(sweep_dir: tuple[Path, dict[str, Any]]) -> None:
    out, report = sweep_dir
    _, rows = read_csv(out / "results.csv")
    header, groups = read_csv(out / "summary.csv")
    assert header[:6] == ["scenario", "config", "controller.standoff_m", "runs", "failed", "pass_rate"]
    assert header[6:11] == [
        "visibility_any_mean",
        "visibility_any_std",
        "visibility_any_min",
        "visibility_any_max",
        "visibility_any_n",
    ]
    assert len(groups) == 2
    for g in groups:
        members = [r for r in rows if r["config"] == g["config"]]
        assert int(g["runs"]) == 2 and int(g["failed"]) == sum(r["error"] != "" for r in members)
        assert float(g["pass_rate"]) == sum(r["pass"] == "true" for r in members) / 2
        for m in ("visibility_any", "human_rmse_m", "min_human_distance_m", "detections"):
            values = np.array([float(r[m]) for r in members if r[m] != ""])
            assert math.isclose(float(g[f"{m}_mean"]), values.mean(), rel_tol=1e-12)
            assert math.isclose(float(g[f"{m}_std"]), values.std(ddof=0), rel_tol=1e-9, abs_tol=1e-15)
            assert float(g[f"{m}_min"]) == values.min() and float(g[f"{m}_max"]) == values.max()
            assert int(g[f"{m}_n"]) == values.size
    # --rank-by default visibility_any, higher is better: the best configuration has the highest mean
    best = report["best"]
    assert [b["rank"] for b in best] == [1, 2] and best[0]["higher_is_better"]
    means = {g["config"]: float(g["visibility_any_mean"]) for g in groups}
    assert best[0]["value"] == max(means.values()) == means[best[0]["config"]]


@pytest.mark.slow
def test_rerun_finishes_only_missing_and_failed_jobs(
    sweep_dir: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    src, _ = sweep_dir
    out = tmp_path / "sw"
    shutil.copytree(src, out)
    _, first = read_csv(out / "results.csv")
    blocked = out / first[3]["run_dir"]
    blocked.unlink()
    done_before = {r["run_dir"]: (out / r["run_dir"] / "summary.json").stat().st_mtime_ns for r in first[:3]}

    code, stdout, err = invoke(
        "tower_inspection", "--seeds", "0:2", *GRID, *FAST, "--out", str(out), "--json"
    )
    assert code in (0, 1), err
    report = json.loads(stdout)
    assert (report["jobs"], report["skipped"], report["ran"], report["failed"]) == (4, 3, 1, 0)
    _, second = read_csv(out / "results.csv")
    assert second[:3] == first[:3]  # rows of skipped jobs read back exactly as they were written
    assert second[3]["error"] == "" and second[3]["visibility_any"] != ""
    for run_dir, mtime in done_before.items():
        assert (out / run_dir / "summary.json").stat().st_mtime_ns == mtime  # not run again

    code, stdout, err = invoke(
        "tower_inspection", "--seeds", "0:3", *GRID, *FAST, "--out", str(out), "--json"
    )
    report = json.loads(stdout)
    assert (report["jobs"], report["skipped"], report["ran"]) == (6, 4, 2)
    _, third = read_csv(out / "results.csv")
    assert [r["seed"] for r in third] == ["0", "1", "2", "0", "1", "2"]


@pytest.mark.parametrize("record", ["[]", '"a string"', "{", "null"])
def test_a_job_record_that_is_not_an_object_means_the_job_runs_again(tmp_path: Path, record: str) -> None:
    key = "tower_inspection|abc"
    (tmp_path / JOB_FILE).write_text(json.dumps({"key": key}))
    (tmp_path / "summary.json").write_text(json.dumps({"partial": False, "metrics": {"collisions": 0}}))
    assert load_done(tmp_path, key) is not None  # a finished job, as recorded
    (tmp_path / JOB_FILE).write_text(record)
    assert load_done(tmp_path, key) is None
