"""`dvnfc score` on hand-written TUM files and goldens: what the plot shows with --align, hints in
the one-line errors (commas, byte-order mark, nanoseconds), the text table's status column, the
bound of a missing metric, and a golden comparison whose plots cannot be written."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cli_run import dvnfc
from synthetic_run import synthetic_run

from dvnfc_cli.commands.score import ScoreRequest, format_score, score_run
from dvnfc_cli.errors import InputError
from dvnfc_cli.io.tum import write_tum
from dvnfc_cli.score.golden import compare_to_golden, record_golden
from dvnfc_cli.score.run_metrics import check_expectations


def _score(*args: str) -> tuple[int, str, str]:
    return dvnfc("score", *args)


def _curve(t: np.ndarray) -> np.ndarray:
    return np.column_stack([np.cos(t), np.sin(0.7 * t), 0.3 * t])


def _write(path: Path, t: np.ndarray, p: np.ndarray) -> Path:
    q = np.tile([0.0, 0.0, 0.0, 1.0], (t.size, 1))
    write_tum(path, t, p, q)
    return path


@pytest.fixture
def pair(tmp_path: Path) -> tuple[Path, Path]:
    """A 3-D reference and a scaled, rotated, shifted estimate of it (Sim(3) recovers it)."""
    t = np.arange(0.0, 10.0, 0.05)
    c, s = np.cos(0.4), np.sin(0.4)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    est = 1.5 * _curve(t) @ rot.T + np.array([2.0, -1.0, 0.5])
    return _write(tmp_path / "ref.tum", t, _curve(t)), _write(tmp_path / "est.tum", t, est)


@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_plot_draws_the_estimate_as_the_ape_saw_it(
    pair: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, align: str
) -> None:
    import dvnfc_cli.score.plots as plots

    seen: dict[str, Any] = {}

    def fake(
        t_ref: Any, p_ref: Any, t_est: Any, p_est: Any, out_png: Path, title: str = "", **_: Any
    ) -> Path:
        seen.update(t_ref=np.asarray(t_ref), p_ref=np.asarray(p_ref), p_est=np.asarray(p_est), title=title)
        return Path(out_png)

    monkeypatch.setattr(plots, "plot_trajectory_comparison", fake)
    ref, est = pair
    result = score_run(ScoreRequest(run=est, against=ref, align=align, plot=tmp_path / "x.png"))
    plotted_err = np.linalg.norm(seen["p_est"] - seen["p_ref"], axis=1)
    assert np.sqrt(np.mean(plotted_err**2)) == pytest.approx(result["ape"]["rmse"], rel=1e-9, abs=1e-12)
    assert f"aligned, {align}" in seen["title"]


def test_plot_shifts_the_estimate_by_the_offset(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import dvnfc_cli.score.plots as plots

    seen: dict[str, Any] = {}

    def fake(
        t_ref: Any, p_ref: Any, t_est: Any, p_est: Any, out_png: Path, title: str = "", **_: Any
    ) -> Path:
        seen["t_est"] = np.asarray(t_est)
        return Path(out_png)

    monkeypatch.setattr(plots, "plot_trajectory_comparison", fake)
    t = np.arange(0.0, 10.0, 0.05)
    ref = _write(tmp_path / "ref.tum", t, _curve(t))
    est = _write(tmp_path / "est.tum", t - 0.5, _curve(t))
    result = score_run(ScoreRequest(run=est, against=ref, offset_s=0.5, plot=tmp_path / "x.png"))
    assert result["ape"]["rmse"] == pytest.approx(0.0, abs=1e-9)
    assert seen["t_est"][0] == pytest.approx(0.0)


@pytest.mark.parametrize(
    ("text", "hint"),
    [
        ("1.0,0,0,0,0,0,0,1\n", "separated by commas"),
        ("1.0, 0, 0, 0, 0, 0, 0, 1\n", "separated by commas"),
        ("1.0 0 0 0 0 0 0 1\n\ufeff2.0 0 0 0 0 0 0 1\n", "byte-order mark inside the file"),
    ],
)
def test_tum_errors_say_what_is_wrong(tmp_path: Path, pair: tuple[Path, Path], text: str, hint: str) -> None:
    bad = tmp_path / "bad.tum"
    bad.write_bytes(text.encode("utf-8"))
    code, out, err = _score(str(bad), "--against", str(pair[0]))
    assert code == 2 and out == ""
    line = 2 if "inside" in hint else 1
    assert err.startswith(f"dvnfc: error: {bad}:{line}: ") and hint in err and err.count("\n") == 1


def test_a_byte_order_mark_at_the_start_is_not_data(tmp_path: Path, pair: tuple[Path, Path]) -> None:
    """As evo reads it: the same APE with and without the mark Windows editors write."""
    plain = json.loads(_score(str(pair[1]), "--against", str(pair[0]), "--json")[1])["ape"]
    marked = tmp_path / "bom.tum"
    marked.write_bytes(b"\xef\xbb\xbf" + pair[1].read_bytes())
    code, out, err = _score(str(marked), "--against", str(pair[0]), "--json")
    assert code == 0, err
    assert json.loads(out)["ape"] == plain


def test_nanosecond_stamps_from_zero_get_a_hint(tmp_path: Path, pair: tuple[Path, Path]) -> None:
    t = np.arange(0.04, 10.0, 0.05)  # a stamp of 0 ns would match the reference's 0 s
    ns = _write(tmp_path / "ns.tum", np.round(t * 1e9), _curve(t))
    for args in ((str(ns), "--against", str(pair[0])), (str(pair[1]), "--against", str(ns))):
        code, _, err = _score(*args)
        assert code == 2 and "no overlap in time" in err
        assert f"the stamps of {ns} look like nanoseconds" in err and err.count("\n") == 1
    late = _write(tmp_path / "late.tum", t + 1000.0, _curve(t))
    code, _, err = _score(str(late), "--against", str(pair[0]))
    assert code == 2 and "no overlap in time" in err and "nanoseconds" not in err


def test_bound_of_a_missing_metric_reads_like_the_others() -> None:
    fails = check_expectations(
        {"settling_time_s": None, "visibility_any": None},
        {
            "settling_time_s_max": 6.0,
            "visibility_any_min": 0.99,
        },
    )
    assert [f["bound"] for f in fails] == ["<= 6.0", ">= 0.99"]


def test_null_distance_with_nothing_near_meets_a_min_bound_but_not_a_max() -> None:
    metrics = {"min_uav_separation_m": None, "min_obstacle_clearance_m": None, "human_rmse_m": None}
    expect = {"min_uav_separation_m_min": 1.0, "min_obstacle_clearance_m_min": 0.5}
    assert check_expectations(metrics, expect) == []
    fails = check_expectations(metrics, {"min_obstacle_clearance_m_max": 9.0, "human_rmse_m_min": 0.0})
    assert [f["metric"] for f in fails] == ["human_rmse_m", "min_obstacle_clearance_m"]
    # a metric that is not there at all (an old summary) is still a failure
    assert [f["metric"] for f in check_expectations({}, expect)] == expect_metrics(expect)


def expect_metrics(expect: dict[str, float]) -> list[str]:
    return sorted(k.rpartition("_")[0] for k in expect)


def test_table_marks_only_expectation_failures_in_the_expect_column() -> None:
    result = {
        "kind": "run",
        "run": "r",
        "scenario": "s",
        "seed": 0,
        "camera": "geometric",
        "metrics": {"human_rmse_m": 0.06, "visibility_any": 0.9},
        "expect": {"human_rmse_m_max": 0.35, "visibility_any_min": 0.99},
        "per_uav": {},
        "golden": {"dir": "g", "pass": False, "trajectories": {}, "plots": []},
        "failures": [
            {"metric": "visibility_any", "value": 0.9, "bound": ">= 0.99", "excess": 0.09, "check": "expect"},
            {
                "metric": "human_rmse_m",
                "value": 0.06,
                "bound": "0.5 ± 0.05",
                "excess": 0.39,
                "check": "golden",
            },
        ],
        "pass": False,
    }
    rows = {line.split()[0]: line for line in format_score(result).splitlines() if line.startswith("  ")}
    assert rows["human_rmse_m"].rstrip().endswith("ok")
    assert rows["visibility_any"].rstrip().endswith("FAIL")


@pytest.fixture(scope="module")
def golden(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record_golden(synthetic_run(), tmp_path_factory.mktemp("g") / "tower_inspection", command="test")


@pytest.mark.slow  # a golden check with its plots refused (~2 s): the fast subset stays under 3 min
def test_golden_regression_stands_when_its_plots_cannot_be_written(golden: Path, tmp_path: Path) -> None:
    run = synthetic_run()
    moved = copy.deepcopy(run)
    moved.data.est_p_m = [p + np.array([0.0, 0.5, 0.0]) for p in moved.data.est_p_m]
    plot_dir = tmp_path / "ro"
    (plot_dir / "golden-uav1_human_est.png").mkdir(parents=True)  # the plot's name is a directory
    with pytest.raises(InputError, match="cannot write plot"):
        compare_to_golden(moved, golden, plot_dir=plot_dir)
    check = compare_to_golden(moved, golden, plot_dir=plot_dir, soft_plots=True)
    assert not check.passed and check.plot_error is not None and "cannot write plot" in check.plot_error
    assert any(f["metric"] == "trajectory.uav1_human_est.max_m" for f in check.failures)
    shutil.rmtree(plot_dir)
    check = compare_to_golden(moved, golden, plot_dir=plot_dir, soft_plots=True)
    assert check.plot_error is None and check.plots


def test_plot_to_a_name_that_is_not_png_is_a_bad_option(tmp_path: Path) -> None:
    """The figure is PNG bytes: `--plot fig.jpg` would write a PNG under a JPEG name."""
    run = tmp_path / "run.tum"
    t = np.linspace(0.0, 5.0, 30)
    _write(run, t, _curve(t))
    code, _, err = _score(str(run), "--against", str(run), "--plot", str(tmp_path / "fig.jpg"))
    assert code == 2
    assert "fig.jpg" in err and ".png" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "fig.jpg").exists()
