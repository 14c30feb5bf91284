"""A golden that would check nothing is a broken golden (exit 2 naming the file), not a pass:
header-only or one-row trajectory CSVs, no CSV at all, no or non-numeric metrics. A run track
without samples is recorded as absent (provenance.json), and its appearance fails a check.
`golden check` validates every golden and override before the first run and before its
progress line."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from synthetic_run import synthetic_run

from dvnfc_cli.errors import InputError
from dvnfc_cli.score.golden import OMITTED_KEY, compare_to_golden, load_golden, read_csv, record_golden
from dvnfc_cli.score.log_reader import LoadedRun

SCENARIO = "tower_inspection"


def _synthetic(*, estimates_of: tuple[int, ...] = (0, 1, 2)) -> LoadedRun:
    return synthetic_run(3.0, estimates_of=estimates_of)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record_golden(_synthetic(), tmp_path_factory.mktemp("root") / SCENARIO, command="test")


@pytest.fixture
def golden(recorded: Path, tmp_path: Path) -> Path:
    g = tmp_path / "root" / SCENARIO
    shutil.copytree(recorded, g)
    return g


def _keep_lines(path: Path, n: int) -> None:
    path.write_text("".join(path.read_text().splitlines(keepends=True)[:n]))


def test_a_header_only_trajectory_is_a_broken_golden(golden: Path) -> None:
    csv = golden / "trajectories" / "uav1.csv"
    _keep_lines(csv, 1)
    with pytest.raises(
        InputError, match=r"uav1\.csv: golden trajectory holds no samples \(only the header\)"
    ):
        load_golden(golden)
    with pytest.raises(InputError, match=r"uav1\.csv: golden trajectory holds no samples"):
        compare_to_golden(_synthetic(), golden)  # was: no failures (a vacuous pass)
    csv.write_text("t_s,x_m,y_m,z_m\n\n\n")  # blank lines are no samples either
    with pytest.raises(InputError, match=r"holds no samples"):
        read_csv(csv)


def test_a_one_sample_trajectory_is_a_broken_golden(golden: Path) -> None:
    _keep_lines(golden / "trajectories" / "uav2_human_est.csv", 2)
    with pytest.raises(
        InputError, match=r"uav2_human_est\.csv: golden trajectory holds 1 sample, at least 2"
    ):
        load_golden(golden)


def test_missing_columns_name_the_file_and_line(golden: Path) -> None:
    csv = golden / "trajectories" / "uav1.csv"
    lines = csv.read_text().splitlines()
    lines[2] = lines[2].rsplit(",", 1)[0] + ","
    csv.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError, match=r"uav1\.csv: line 3: not a number"):
        load_golden(golden)
    csv.write_text("t_s,x_m,y_m\n0.0,1,2\n0.1,1,2\n")
    with pytest.raises(InputError, match=r"uav1\.csv: line 1: expected the header"):
        load_golden(golden)


def test_no_trajectory_files_is_a_broken_golden(golden: Path) -> None:
    for f in (golden / "trajectories").glob("*.csv"):
        f.unlink()
    with pytest.raises(InputError, match=r"trajectories: no trajectory CSV files"):
        load_golden(golden)


@pytest.mark.parametrize(
    "metrics, message",
    [
        ({}, r"metrics\.json: holds no metrics"),
        ({"collisions": "abc"}, r"metrics\.json: collisions: expected a finite number or null, got \"abc\""),
        ({"collisions": True}, r"collisions: expected a finite number or null, got true"),
        ({"collisions": [1]}, r"collisions: expected a finite number or null, got \[1\]"),
    ],
)
def test_empty_or_non_numeric_metrics_are_a_broken_golden(golden: Path, metrics: dict, message: str) -> None:
    (golden / "metrics.json").write_text(json.dumps(metrics))
    with pytest.raises(InputError, match=message):  # "abc" and [1] were a traceback, true a bound exceeded
        load_golden(golden)


def test_a_track_without_samples_is_recorded_as_absent_and_checked(tmp_path: Path) -> None:
    run = _synthetic(estimates_of=(0, 1))
    g = record_golden(run, tmp_path / SCENARIO, command="test")
    assert not (g / "trajectories" / "uav3_human_est.csv").exists()
    prov = json.loads((g / "provenance.json").read_text())
    assert prov[OMITTED_KEY] == ["uav3_human_est"]
    assert "uav3_human_est" not in (g / "tolerance.yaml").read_text()
    assert compare_to_golden(run, g).failures == []  # the golden loads and matches its own run
    appeared = compare_to_golden(_synthetic(), g).failures
    assert [f["metric"] for f in appeared] == ["trajectory.uav3_human_est.present"]
    assert appeared[0]["value"] == 21  # 1.0 .. 3.0 s on the 10 Hz clock
    # re-recording with the estimate present writes it and drops the note
    g2 = record_golden(_synthetic(), g, command="test")
    assert (g2 / "trajectories" / "uav3_human_est.csv").is_file()
    assert OMITTED_KEY not in json.loads((g2 / "provenance.json").read_text())


def _golden_check(root: Path, out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "dvnfc_cli.cli", "golden", "check", "--golden-dir", str(root)]
    return subprocess.run(
        [*cmd, "--out", str(out), *extra],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env={**os.environ, "MUJOCO_GL": "egl"},
        cwd=root.parent,
    )


def test_golden_check_of_a_header_only_csv_exits_2_before_running(golden: Path, tmp_path: Path) -> None:
    csv = golden / "trajectories" / "uav1.csv"
    _keep_lines(csv, 1)
    out = tmp_path / "out"
    proc = _golden_check(golden.parent, out)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert proc.stderr.strip().splitlines() == [
        f"dvnfc: error: {csv}: golden trajectory holds no samples (only the header), at least 2 are "
        "needed: a broken golden (re-record it with `dvnfc golden update`)"
    ]
    assert not out.exists()  # nothing was simulated


def test_golden_check_with_a_bad_override_is_one_line(golden: Path, tmp_path: Path) -> None:
    proc = _golden_check(golden.parent, tmp_path / "out", "--set", "controller.bogus=1")
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "controller.bogus" in lines[0], proc.stderr  # no `checking ...` first
