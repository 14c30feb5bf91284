"""`dvnfc score` and `dvnfc golden` on a real (short, geometric-camera) closed-loop run.

One module-scoped run, made by `dvnfc golden update` itself (so it is also the golden), is
scored from its log and compared with its live summary, with evo reading the same run.mcap,
against its golden, and re-run by `golden check` untouched (passes) and with one controller
gain perturbed (fails, naming the metrics).
"""

from __future__ import annotations

import copy
import json
import logging
import math
import shutil
from argparse import Namespace
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cli_run import dvnfc
from synthetic_run import synthetic_run

from dvnfc_cli.score.golden import load_golden
from dvnfc_cli.score.log_reader import load_run, per_uav_human_error, run_data_from_log
from dvnfc_cli.score.run_metrics import FALSE_DETECTION_M, compute_metrics

DURATION_S = "9"
EXPECT_OVERRIDE = "expect.visibility_all_min=0.99"
"""Makes the run fail one expectation on purpose (all three cameras rarely see him at once)."""
CLEARANCE_LOG_ROUNDING_M = 5e-7
"""/dvnfc/status stores clearances rounded to 1e-6 m (dvnfc_cli.io.run_log)."""


def _invoke(*args: str) -> tuple[int, str, str]:
    return dvnfc(*args)


class Recorded:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.golden_root = root / "golden"
        self.golden = self.golden_root / "tower_inspection"
        self.run = root / "update" / "tower_inspection"


@pytest.fixture(scope="module")
def rec(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    r = Recorded(tmp_path_factory.mktemp("score"))
    code, out, err = _invoke(
        "golden",
        "update",
        "tower_inspection",
        "--camera",
        "geometric",
        "--duration",
        DURATION_S,
        "--set",
        EXPECT_OVERRIDE,
        "--golden-dir",
        str(r.golden_root),
        "--out",
        str(r.root / "update"),
        "--json",
    )
    assert code == 0, err
    done = json.loads(out)
    assert done[0]["golden"] == str(r.golden) and done[0]["run_dir"] == str(r.run)
    return r


def _summary(run: Path) -> dict[str, Any]:
    return json.loads((run / "summary.json").read_text())


def _assert_metrics_equal(ours: dict[str, Any], live: dict[str, Any], skip: tuple[str, ...]) -> None:
    assert set(ours) == set(live)
    for name, want in live.items():
        if name in skip:
            continue
        got = ours[name]
        if want is None or got is None:
            assert got is None and want is None, name
        elif isinstance(want, int) and not isinstance(want, bool):
            assert got == want, name
        else:
            tol = CLEARANCE_LOG_ROUNDING_M if name == "min_obstacle_clearance_m" else 1e-9
            assert math.isclose(got, want, rel_tol=0.0, abs_tol=tol), (name, got, want)


# --------------------------------------------------------------------------- metrics from the log


def test_metrics_from_log_equal_the_live_summary(rec: Recorded) -> None:
    data, sc = run_data_from_log(rec.run / "run.mcap")
    assert sc.name == "tower_inspection" and sc.duration_s == float(DURATION_S)
    live = _summary(rec.run)["metrics"]
    _assert_metrics_equal(compute_metrics(data), live, skip=("realtime_factor",))
    # the live run had something to compare: estimates, detections, formation motion
    assert live["detections"] > 100 and live["human_rmse_m"] is not None and live["path_length_m"] > 1.0


def test_log_alone_scores_the_same_without_timings(rec: Recorded, tmp_path: Path) -> None:
    shutil.copy(rec.run / "run.mcap", tmp_path / "run.mcap")
    data, _ = run_data_from_log(tmp_path / "run.mcap")
    ours = compute_metrics(data)
    timing = ("realtime_factor", "controller_step_ms_p50", "controller_step_ms_p99")
    assert all(ours[k] is None for k in timing)
    _assert_metrics_equal(ours, _summary(rec.run)["metrics"], skip=timing)


def test_a_partial_run_does_not_pass_its_score(rec: Recorded, tmp_path: Path) -> None:
    """An interrupted run (summary.json `partial`) fails `score` whatever its metrics, with a
    `duration_s` failure saying how far it got; the complete log alone is not partial."""
    run = tmp_path / "cut"
    shutil.copytree(rec.run, run)
    summary = _summary(run)
    summary["partial"] = True
    (run / "summary.json").write_text(json.dumps(summary))
    code, out, err = _invoke("score", str(run), "--json")
    assert code == 1, err
    doc = json.loads(out)
    assert doc["partial"] is True and doc["pass"] is False
    (cut,) = [f for f in doc["failures"] if f["check"] == "complete"]
    assert cut["metric"] == "duration_s" and cut["bound"] == f">= {float(DURATION_S):g} (interrupted)"
    assert cut["value"] == pytest.approx(float(DURATION_S)) and cut["excess"] == pytest.approx(0.0, abs=1e-9)
    code, out, _ = _invoke("score", str(run))
    assert "FAIL duration_s:" in out and "(interrupted)" in out
    alone = tmp_path / "alone"
    alone.mkdir()
    shutil.copy(rec.run / "run.mcap", alone / "run.mcap")
    code, out, _ = _invoke("score", str(alone), "--json")
    doc = json.loads(out)
    assert doc["partial"] is False and not [f for f in doc["failures"] if f["check"] == "complete"]


def test_score_json_reports_the_failed_expectation(rec: Recorded) -> None:
    code, out, err = _invoke("score", str(rec.run), "--json")
    assert code == 1, err
    doc = json.loads(out)
    assert doc["run"] == str(rec.run) and doc["pass"] is False
    _assert_metrics_equal(doc["metrics"], _summary(rec.run)["metrics"], skip=("realtime_factor",))
    # the same verdict as the live run (a 9 s run also misses the corpus' own expectations)
    live = _summary(rec.run)["failures"]
    assert [f["metric"] for f in doc["failures"]] == [f["metric"] for f in live]
    assert all(f["check"] == "expect" for f in doc["failures"])
    value = doc["metrics"]["visibility_all"]
    ours = next(f for f in doc["failures"] if f["metric"] == "visibility_all")
    assert ours == {
        "metric": "visibility_all",
        "value": value,
        "bound": ">= 0.99",
        "excess": 0.99 - value,
        "check": "expect",
    }


def test_score_table_names_metric_value_bound_and_excess(rec: Recorded) -> None:
    code, out, _ = _invoke("score", str(rec.run / "run.mcap"))
    assert code == 1
    line = next(ln for ln in out.splitlines() if ln.startswith("FAIL visibility_all"))
    assert "bound >= 0.99" in line and "excess" in line
    assert out.rstrip().endswith("FAIL")


# --------------------------------------------------------------------------- evo on run.mcap


def _evo_ape_mcap(mcap: Path, ref_topic: str, est_topic: str) -> dict[str, float]:
    """What `evo_ape mcap RUN.mcap REF_TOPIC EST_TOPIC` computes, through evo's own CLI loader."""
    pytest.importorskip("evo")
    from evo import main_ape
    from evo.cli.common_ape_rpe import load_trajectories
    from evo.core import sync
    from evo.core.metrics import PoseRelation

    logging.getLogger("evo").setLevel(logging.ERROR)
    args = Namespace(subcommand="mcap", bag=str(mcap), ref_topic=ref_topic, est_topic=est_topic)
    traj_ref, traj_est = load_trajectories(args)
    traj_ref, traj_est = sync.associate_trajectories(traj_ref, traj_est, max_diff=0.01)
    res = main_ape.ape(copy.deepcopy(traj_ref), copy.deepcopy(traj_est), PoseRelation.translation_part)
    return {**res.stats, "n_matched": traj_est.num_poses}


@pytest.mark.parametrize("uav", ["uav1", "uav3"])
def test_evo_on_run_mcap_agrees_with_our_per_uav_error(rec: Recorded, uav: str) -> None:
    evo_stats = _evo_ape_mcap(rec.run / "run.mcap", "/human/ground_truth/pose", f"/{uav}/human_estimate")
    per_uav = per_uav_human_error(load_run(rec.run).data)[uav]
    assert per_uav["human_rmse_m"] == pytest.approx(evo_stats["rmse"], abs=1e-6)
    assert per_uav["human_error_max_m"] == pytest.approx(evo_stats["max"], abs=1e-6)
    assert per_uav["estimates"] == evo_stats["n_matched"]
    code, out, err = _invoke("score", str(rec.run), "--against", str(rec.run), "--uav", uav, "--json")
    assert code == 1, err  # the expectation still fails; the APE is reported regardless
    ape = json.loads(out)["ape"]
    for key in ("rmse", "mean", "median", "std", "min", "max", "sse", "n_matched"):
        assert ape[key] == pytest.approx(evo_stats[key], abs=1e-6), key


def test_against_the_runs_own_tum_files(rec: Recorded) -> None:
    tum = rec.run / "trajectories"
    code, out, err = _invoke(
        "score", str(tum / "uav1_human_est.tum"), "--against", str(tum / "human_gt.tum"), "--json"
    )
    assert code == 0, err
    from_tum = json.loads(out)["ape"]
    _, out, _ = _invoke("score", str(rec.run), "--against", str(tum / "human_gt.tum"), "--json")
    from_log = json.loads(out)["ape"]
    assert from_tum["n_matched"] == from_log["n_matched"]
    assert from_tum["rmse"] == pytest.approx(from_log["rmse"], abs=1e-6)  # TUM files hold 9 decimals


def test_unknown_uav_is_exit_2(rec: Recorded) -> None:
    code, _, err = _invoke("score", str(rec.run), "--against", str(rec.run), "--uav", "uav9")
    assert code == 2 and "uav9" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize(
    "option", [["--uav", "uav1"], ["--align", "sim3"], ["--t-max-diff", "0.5"], ["--t-offset", "5"]]
)
def test_ape_options_without_against_are_exit_2(rec: Recorded, option: list[str]) -> None:
    code, out, err = _invoke("score", str(rec.run), *option)
    assert code == 2 and out == "" and err.strip().endswith("; add --against"), err
    assert option[0] in err and len(err.strip().splitlines()) == 1


# --------------------------------------------------------------------------- plots and report


class _Tags(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags.append((tag, dict(attrs)))


def test_plot_and_self_contained_report(rec: Recorded, tmp_path: Path) -> None:
    png, html = tmp_path / "run.png", tmp_path / "out" / "report.html"
    code, out, err = _invoke(
        "score", str(rec.run), "--plot", str(png), "--report", str(html), "--against", str(rec.run)
    )
    assert code == 1, err
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # with --against, the comparison as evo_ape --plot draws it, next to --plot (and named)
    ape_png = tmp_path / "run_ape.png"
    assert f"plot {png}" in out and f"ape plot {ape_png}" in out
    assert ape_png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and ape_png.read_bytes() != png.read_bytes()
    text = html.read_text()
    p = _Tags()
    p.feed(text)
    imgs = [a for t, a in p.tags if t == "img"]
    assert len(imgs) == 2  # the run figure and the estimate-vs-reference comparison
    assert all(str(a["src"]).startswith("data:image/png;base64,") for a in imgs)
    assert not [a for t, a in p.tags if t in ("script", "link")]
    assert "http://" not in text and "https://" not in text
    assert 'id="metrics"' in text and 'id="scenario"' in text and 'id="ape"' in text
    assert '<tr class="fail"><td>visibility_all</td>' in text


# --------------------------------------------------------------------------- goldens


def test_golden_directory_holds_what_spec_lists(rec: Recorded) -> None:
    g = load_golden(rec.golden)
    assert set(g.trajectories) == {
        "human_gt",
        "uav1",
        "uav2",
        "uav3",
        "uav1_human_est",
        "uav2_human_est",
        "uav3_human_est",
    }
    t, _ = g.trajectories["uav1"]
    assert t[0] == 0.0 and t[-1] == float(DURATION_S) and t.size == 10 * int(DURATION_S) + 1
    prov = g.provenance
    assert prov["camera"] == "geometric" and prov["renderer"] == "geometric" and prov["seed"] == 0
    assert prov["duration_s"] == float(DURATION_S) and prov["overrides"] == [EXPECT_OVERRIDE]
    assert prov["command"].startswith("dvnfc golden update tower_inspection --camera geometric --seed 0")
    for key in ("dvnfc_version", "platform", "python", "numpy", "scenario_sha256"):
        assert prov[key]
    assert (rec.golden / "tolerance.yaml").read_text().startswith("# Tolerances")
    metrics = json.loads((rec.golden / "metrics.json").read_text())
    assert (
        "realtime_factor" not in metrics
        and metrics["detections"] == _summary(rec.run)["metrics"]["detections"]
    )


@pytest.mark.slow  # a few seconds: the fast subset stays under 3 min on a slow day
def test_score_against_its_golden_and_a_doctored_one(rec: Recorded, tmp_path: Path) -> None:
    code, out, _ = _invoke("score", str(rec.run), "--golden", str(rec.golden_root), "--json")
    doc = json.loads(out)
    assert code == 1 and all(f["check"] == "expect" for f in doc["failures"])  # only expectations
    assert doc["golden"]["pass"] is True
    assert all(d["max_m"] == 0.0 for d in doc["golden"]["trajectories"].values())

    doctored = tmp_path / "golden"
    shutil.copytree(rec.golden, doctored)
    m = json.loads((doctored / "metrics.json").read_text())
    m["detections"] += 100  # allowed: 2 % of the golden's count
    (doctored / "metrics.json").write_text(json.dumps(m))
    code, out, _ = _invoke("score", str(rec.run), "--golden", str(doctored), "--json")
    fails = {f["metric"]: f for f in json.loads(out)["failures"] if f["check"] == "golden"}
    assert code == 1 and list(fails) == ["detections"]
    f = fails["detections"]
    assert f["golden"] == m["detections"] and f["value"] == m["detections"] - 100
    assert f["excess"] == pytest.approx(100 - 0.02 * m["detections"])
    assert (rec.run / "golden-uav1.png").is_file()  # plots next to the run on failure
    assert json.loads(out)["golden"]["camera_changed"] is None  # both geometric

    # a golden of the other camera mode: said, as the likely reason of the failures
    prov = json.loads((doctored / "provenance.json").read_text())
    (doctored / "provenance.json").write_text(json.dumps({**prov, "camera": "rendered"}))
    code, out, _ = _invoke("score", str(rec.run), "--golden", str(doctored))
    assert "the golden was recorded with --camera rendered, this run is geometric" in out


@pytest.mark.slow  # a few seconds: the fast subset stays under 3 min on a slow day
def test_golden_check_untouched_passes_and_a_perturbed_gain_fails(rec: Recorded) -> None:
    code, out, err = _invoke(
        "golden", "check", "--golden-dir", str(rec.golden_root), "--out", str(rec.root / "c0"), "--json"
    )
    assert code == 0, err
    doc = json.loads(out)
    assert doc["checked"] == ["tower_inspection"] and doc["failed"] == []

    code, out, err = _invoke(
        "golden",
        "check",
        "tower_inspection",
        "--golden-dir",
        str(rec.golden_root),
        "--out",
        str(rec.root / "c1"),
        "--set",
        "controller.standoff_m=6",
    )
    assert code == 1, err
    assert "FAIL tower_inspection" in out
    assert "FAIL trajectory.uav1.rmse_m:" in out and "FAIL standoff_error_rmse_m:" in out
    run_dir = rec.root / "c1" / "tower_inspection"
    report = json.loads((run_dir / "golden_check.json").read_text())
    names = {f["metric"] for f in report["failures"]}
    assert {"trajectory.uav1.rmse_m", "trajectory.uav1.max_m", "standoff_error_rmse_m"} <= names
    assert "trajectory.human_gt.rmse_m" not in names  # the worker's scripted path did not move
    for f in report["failures"]:
        assert f["excess"] is None or f["excess"] > 0
    assert report["scenario_changed"] is True
    assert (run_dir / "golden-uav1.png").read_bytes()[:4] == b"\x89PNG"


@pytest.mark.slow  # a few seconds: the fast subset stays under 3 min on a slow day
def test_golden_check_that_passes_says_the_scenario_changed(rec: Recorded) -> None:
    """The note is not only for failures: an edited scenario needs a golden update either way."""
    argv = ["golden", "check", "--golden-dir", str(rec.golden_root), "--out", str(rec.root / "c2")]
    code, out, err = _invoke(*argv, "--set", "description=edited")
    assert code == 0, err
    lines = out.splitlines()
    ok = next(i for i, line in enumerate(lines) if line.startswith("ok   tower_inspection"))
    note = lines[ok + 1]  # the key, the recorded value cut short, the new one
    assert note.startswith(
        "  note: the resolved scenario differs from the golden's: description: \"Paper scen"
    )
    assert note.endswith('\u2026 -> "edited" (the --set options change it)') and len(note) < 160
    code, out, err = _invoke(*argv, "--set", "description=edited", "--json")
    assert json.loads(out)["scenario_changed"] == ["tower_inspection"]
    (diff,) = json.loads(out)["scenario_diff"]["tower_inspection"]
    assert diff.startswith('description: "Paper scenario') and diff.endswith(' -> "edited"')


def test_golden_check_refuses_unknown_scenario_and_update_needs_a_name(rec: Recorded) -> None:
    code, _, err = _invoke("golden", "check", "no_such", "--golden-dir", str(rec.golden_root))
    assert code == 2 and "no golden for 'no_such'" in err
    code, _, err = _invoke("golden", "check", "--golden-dir", str(rec.root / "empty"))
    assert code == 2 and "no golden directories" in err


def test_visibility_counts_only_detections_of_the_worker() -> None:
    """A detection more than FALSE_DETECTION_M from the worker (an orange cone) is a false
    detection and does not make the worker 'seen': visibility is over detections of him."""

    d = synthetic_run(5.0).data
    ticks = sorted(set(d.cam_t_s))
    assert len(ticks) == 41 and len(d.cam_t_s) == 3 * 41
    # at the first 10 tick times every UAV's detection is a cone 10 m off; at the next 10, only
    # uav1's (the other two still see him)
    for row, t in enumerate(d.cam_t_s):
        k = ticks.index(t)
        if k < 10 or (k < 20 and d.cam_uav[row] == 0):
            d.cam_det_p_m[row] = d.cam_det_p_m[row] + np.array([10.0, 0.0, 0.0])
    m = compute_metrics(d)
    assert m["detections"] == 3 * 41
    assert m["false_detections"] == 3 * 10 + 10
    assert m["visibility_any"] == pytest.approx(31 / 41)
    assert m["visibility_all"] == pytest.approx(21 / 41)
    assert m["gt_visibility_any"] == 1.0
    # a detection just inside the radius is of him
    d2 = synthetic_run(5.0).data
    d2.cam_det_p_m = [p + np.array([FALSE_DETECTION_M * 0.99 - 0.01, 0.0, 0.0]) for p in d2.cam_det_p_m]
    assert compute_metrics(d2)["visibility_all"] == 1.0


def test_visibility_is_null_without_camera_ticks() -> None:
    d = synthetic_run(0.5).data  # cameras start at 1 s
    assert not d.cam_t_s
    m = compute_metrics(d)
    assert m["visibility_any"] is None and m["visibility_all"] is None and m["gt_visibility_any"] is None
    assert m["detections"] == 0 and m["false_detections"] == 0


def test_against_defaults_to_the_first_uav_that_has_an_estimate(tmp_path: Path) -> None:
    """uav1 failed at the start: it has no fused estimate, and the default took it anyway (exit 2)."""
    run = tmp_path / "r"
    code, _, err = _invoke(
        "simulate", "--camera", "geometric", "--duration", "12", "--out", str(run),
        "--set", "faults=[{kind: uav_failure, uav: uav1, at_s: 0.0}]",
    )  # fmt: skip
    assert code in (0, 1), err
    code, out, err = _invoke("score", str(run), "--against", str(run), "--json")
    assert code in (0, 1), err
    doc = json.loads(out)
    assert doc["against"]["estimate"].endswith("/uav2/human_estimate") and doc["ape"]["n_matched"] > 0
    code, _, err = _invoke("score", str(run), "--against", str(run), "--uav", "uav1")
    assert code == 2 and "uav1 published no fused estimate" in err  # asked for by name: said
