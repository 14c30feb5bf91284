"""Golden directories without a simulator: canonical CSV, the 10 Hz clock, tolerances, the check's
arithmetic on a synthetic run whose deviations are known in closed form."""

from __future__ import annotations

import copy
import json
import os
import shutil
import signal
from pathlib import Path

import numpy as np
import pytest
from synthetic_run import synthetic_run

from dvnfc_cli.errors import InputError, Stopped
from dvnfc_cli.score import golden as golden_module
from dvnfc_cli.score.golden import (
    compare_to_golden,
    golden_clock_s,
    list_goldens,
    load_golden,
    load_tolerance,
    read_csv,
    record_golden,
    write_csv,
)
from dvnfc_cli.score.log_reader import LoadedRun


@pytest.fixture(scope="module")
def golden(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return record_golden(synthetic_run(), tmp_path_factory.mktemp("g") / "tower_inspection", command="test")


def test_csv_is_lossless_and_canonical(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(1e-3, 1.0, 200))
    p = rng.normal(0.0, 1.0, (200, 3)) * np.array([1e-12, 1.0, 1e9])
    write_csv(tmp_path / "a.csv", t, p)
    t2, p2 = read_csv(tmp_path / "a.csv")
    assert np.array_equal(t, t2) and np.array_equal(p, p2)  # bit for bit
    write_csv(tmp_path / "b.csv", t2, p2)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert (tmp_path / "a.csv").read_text().splitlines()[0] == "t_s,x_m,y_m,z_m"


def test_csv_errors_name_file_and_line(tmp_path: Path) -> None:
    f = tmp_path / "bad.csv"
    f.write_text("t_s,x_m,y_m,z_m\n0.0,1,2,3\n0.1,1,2\n")
    with pytest.raises(InputError, match=r"bad\.csv: line 3: expected 4 columns"):
        read_csv(f)
    f.write_text("t_s,x_m,y_m,z_m\n0.1,1,2,3\n0.1,1,2,3\n")
    with pytest.raises(InputError, match=r"line 3: t_s 0.1 is not after"):
        read_csv(f)


def test_golden_clock_is_k_over_10_with_the_end_included() -> None:
    c = golden_clock_s(9.0)
    assert c.size == 91 and c[0] == 0.0 and c[-1] == 9.0 and c[3] == 0.3
    assert golden_clock_s(9.05)[-1] == 9.0
    assert golden_clock_s(15.000000000000002).size == 151  # a float duration just past 15 s


def test_record_is_deterministic_and_matches_itself(golden: Path, tmp_path: Path) -> None:
    again = record_golden(synthetic_run(), tmp_path / "tower_inspection", command="test")
    for name in (
        "metrics.json",
        "tolerance.yaml",
        "trajectories/uav1.csv",
        "trajectories/uav2_human_est.csv",
    ):
        assert (golden / name).read_bytes() == (again / name).read_bytes(), name
    check = compare_to_golden(synthetic_run(), golden)
    assert check.failures == []
    assert all(d["rmse_m"] == 0.0 and d["missing"] == 0 for d in check.deviations.values())
    t, _ = read_csv(golden / "trajectories" / "uav1_human_est.csv")
    assert t[0] == 1.0 and t[-1] == 10.0  # defined only where the estimate exists


def _shifted(dx_m: float) -> LoadedRun:
    run = synthetic_run()
    d = copy.deepcopy(run.data)
    d.uav_p_m = [p + np.array([[dx_m, 0.0, 0.0], [0, 0, 0], [0, 0, 0]]) for p in d.uav_p_m]
    run.data = d
    return run


def test_a_shifted_uav_fails_its_rmse_bound_by_the_exact_excess(golden: Path) -> None:
    check = compare_to_golden(_shifted(0.2), golden)
    traj = {f["metric"]: f for f in check.failures if f["metric"].startswith("trajectory.")}
    assert list(traj) == ["trajectory.uav1.rmse_m"]  # 0.2 m is within max_m 0.3
    f = traj["trajectory.uav1.rmse_m"]
    assert f["value"] == pytest.approx(0.2, abs=1e-12) and f["excess"] == pytest.approx(0.1, abs=1e-12)
    assert f["bound"] == "<= 0.1" and f["check"] == "golden"
    assert check.deviations["uav1"]["max_m"] == pytest.approx(0.2, abs=1e-12)
    assert check.deviations["uav2"]["max_m"] == 0.0


def test_edited_tolerances_apply(golden: Path, tmp_path: Path) -> None:
    import shutil

    g = tmp_path / "tower_inspection"
    shutil.copytree(golden, g)
    text = (g / "tolerance.yaml").read_text()
    text = text.replace("uav1: {rmse_m: 0.1,", "uav1: {rmse_m: 0.25,")
    (g / "tolerance.yaml").write_text(text)
    names = {f["metric"] for f in compare_to_golden(_shifted(0.2), g).failures}
    assert not any(n.startswith("trajectory.") for n in names)
    # a metric set to `skip` is not compared
    failing = sorted(names)
    for name in failing:
        text = text.replace(f"  {name}: {{", f"  {name}: skip  # {{")
    (g / "tolerance.yaml").write_text(text)
    assert compare_to_golden(_shifted(0.2), g).failures == []


def test_a_metrics_default_applies_to_every_metric_the_file_does_not_name(tmp_path: Path) -> None:
    """`metrics: default:` is for names not listed, the built-in table's included (it was only
    used for metrics outside that table, i.e. never for SPEC's); `default: skip` skips them."""
    tol = tmp_path / "tolerance.yaml"
    tol.write_text("metrics:\n  default: {abs: 100000}\n  detections: {abs: 1}\n")
    t = load_tolerance(tol)
    assert t.for_metric("min_uav_separation_m") == {"abs": 100000.0}
    assert t.for_metric("visibility_any") == {"abs": 100000.0}
    assert t.for_metric("detections") == {"abs": 1.0}
    tol.write_text("metrics:\n  default: skip\n")
    t = load_tolerance(tol)
    assert t.for_metric("human_rmse_m") is None and not t.empty
    tol.write_text("trajectories: {}\n")
    assert load_tolerance(tol).for_metric("visibility_all") == {"abs": 0.05}  # the built-in bound


def test_a_golden_path_that_is_not_there_or_a_file_says_so(tmp_path: Path) -> None:
    from dvnfc_cli.score.golden import find_golden_dir

    with pytest.raises(InputError, match="no such golden directory"):
        find_golden_dir(tmp_path / "nope", "tower_inspection")
    (tmp_path / "ref.tum").write_text("0 0 0 0 0 0 0 1\n")
    with pytest.raises(InputError, match="is a file, not a golden directory"):
        find_golden_dir(tmp_path / "ref.tum", "tower_inspection")


def test_a_metrics_default_loosens_a_whole_check(golden: Path, tmp_path: Path) -> None:
    g = tmp_path / "tower_inspection"
    shutil.copytree(golden, g)
    shifted = _shifted(0.2)
    assert any(not f["metric"].startswith("trajectory.") for f in compare_to_golden(shifted, g).failures)
    (g / "tolerance.yaml").write_text(
        "trajectories:\n  default: {rmse_m: 1, max_m: 1}\nmetrics:\n  default: skip\n"
    )
    check = compare_to_golden(shifted, g)
    assert not [f for f in check.failures if not f["metric"].startswith("trajectory.")]


def test_a_golden_trajectory_file_that_is_gone_fails_the_check_not_skips_it(
    golden: Path, tmp_path: Path
) -> None:
    g = tmp_path / "tower_inspection"
    shutil.copytree(golden, g)
    assert compare_to_golden(synthetic_run(), g).failures == []
    (g / "trajectories" / "uav1.csv").unlink()
    with pytest.raises(InputError, match=r"trajectories\.uav1: the golden has no trajectories/uav1\.csv"):
        load_golden(g)  # its tolerance.yaml names it: one line naming the file
    (g / "tolerance.yaml").unlink()  # the defaults name no trajectory: the check says it
    check = compare_to_golden(_shifted(0.2), g)  # a regression of uav1 would otherwise go unseen
    (f,) = (f for f in check.failures if f["metric"].startswith("trajectory."))
    assert f["metric"] == "trajectory.uav1" and f["value"] is None
    assert f["bound"] == "present in the golden (the run has it; the golden has no trajectories/uav1.csv)"


def test_a_golden_track_cut_at_a_row_boundary_is_refused(golden: Path, tmp_path: Path) -> None:
    """A UAV's or the worker's CSV cut after a whole row reads as a shorter run (the check would
    compare its first seconds and pass): refused, naming the file. An estimate may end early."""
    for name, ok in (("uav2", False), ("human_gt", False), ("uav2_human_est", True)):
        g = tmp_path / name / "tower_inspection"
        shutil.copytree(golden, g)
        f = g / "trajectories" / f"{name}.csv"
        lines = f.read_text().splitlines(keepends=True)
        f.write_text("".join(lines[: len(lines) // 3]))
        if ok:
            load_golden(g)
            continue
        with pytest.raises(
            InputError, match=rf"{name}\.csv: spans 0\.\.[0-9.]+ s, the golden's run 0\.\.10 s"
        ):
            load_golden(g)


def test_missing_estimate_samples_are_reported(golden: Path) -> None:
    run = synthetic_run()
    d = copy.deepcopy(run.data)
    keep = [k for k, (t, u) in enumerate(zip(d.est_t_s, d.est_uav, strict=True)) if not (u == 0 and t > 8.0)]
    d.est_t_s = [d.est_t_s[k] for k in keep]
    d.est_uav = [d.est_uav[k] for k in keep]
    d.est_p_m = [d.est_p_m[k] for k in keep]
    run.data = d
    check = compare_to_golden(run, golden)
    miss = [f for f in check.failures if f["metric"] == "trajectory.uav1_human_est.missing"]
    assert len(miss) == 1 and miss[0]["value"] == 20  # 8.1 .. 10.0 s on the 10 Hz clock
    assert miss[0]["excess"] == 20 - 3


def test_bad_tolerance_file_names_the_field(tmp_path: Path) -> None:
    f = tmp_path / "tolerance.yaml"
    f.write_text("trajectories:\n  uav1: {rmse: 0.1}\n")
    with pytest.raises(InputError, match=r"tolerance\.yaml: trajectories\.uav1\.rmse: unknown key"):
        load_tolerance(f)
    f.write_text("metrics:\n  human_rmse_m: {abs: -1}\n")
    with pytest.raises(InputError, match=r"metrics\.human_rmse_m\.abs: must be a non-negative number"):
        load_tolerance(f)
    f.write_text("metric:\n  x: 1\n")
    with pytest.raises(InputError, match=r"metric: unknown key"):
        load_tolerance(f)
    # a section that is not a mapping, and a misspelt metric (whose tolerance would do nothing)
    for text, match in (
        ("trajectories: 5\n", r"trajectories: expected a mapping of names to bounds, got int"),
        ("metrics: [1]\n", r"metrics: expected a mapping of names to bounds, got list"),
        ("metrics:\n  human_rmse: {abs: 1}\n", r"metrics\.human_rmse: not a metric .*'human_rmse_m'"),
        (
            "trajectories:\n  uav1: {missing_max: 1.5}\n",
            r"uav1\.missing_max: must be a whole number of samples",
        ),
    ):
        f.write_text(text)
        with pytest.raises(InputError, match=match):
            load_tolerance(f)


def test_a_repeated_key_in_a_golden_file_is_refused_not_last_one_wins(golden: Path, tmp_path: Path) -> None:
    """A second `metrics:` section would replace the first whole: every other metric back on the
    defaults and this one on +-100, a regression check loosened without anyone noticing."""
    f = tmp_path / "tolerance.yaml"
    f.write_text("metrics:\n  human_rmse_m: {abs: 0.1}\nmetrics: {human_rmse_m: {abs: 100}}\n")
    with pytest.raises(
        InputError,
        match=r"tolerance\.yaml: tolerances: invalid YAML at line 3, column 1: duplicate key 'metrics'",
    ):
        load_tolerance(f)
    f.write_text("metrics:\n  human_rmse_m: {abs: 1e-3, rel: 0}\n")  # YAML 1.2 numbers, as in scenarios
    assert load_tolerance(f).for_metric("human_rmse_m") == {"abs": 1e-3, "rel": 0.0}
    copy_dir = tmp_path / "g"
    shutil.copytree(golden, copy_dir)
    metrics = copy_dir / "metrics.json"
    metrics.write_text(metrics.read_text().replace("{", '{"collisions": 5, ', 1))
    with pytest.raises(
        InputError, match=r"metrics\.json: cannot read: duplicate key 'collisions' at line \d+, column \d+ "
    ):
        load_golden(copy_dir)


def test_golden_of_another_scenario_is_refused(golden: Path) -> None:
    import dataclasses

    run = synthetic_run()
    run.scenario = dataclasses.replace(run.scenario, name="other")
    with pytest.raises(InputError, match=r"golden is for scenario 'tower_inspection', the run is 'other'"):
        compare_to_golden(run, golden)


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("failure", [KeyboardInterrupt, OSError(28, "No space left on device")])
def test_an_update_that_stops_half_way_leaves_the_old_golden_whole(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failure: BaseException | type[BaseException]
) -> None:
    """An interrupt (three Ctrl-C presses get through) or a full disk while the files are written:
    the golden is the old recording, file for file, and no staging directory is left."""
    out = record_golden(synthetic_run(), tmp_path / "tower_inspection", command="old")
    (out / "NOTES.md").write_text("the user's own file\n")
    before = _tree(out)
    written: list[Path] = []

    def failing_csv(path: Path, t_s: np.ndarray, p_m: np.ndarray) -> None:
        if written:
            raise failure
        written.append(path)
        write_csv(path, t_s, p_m)

    monkeypatch.setattr(golden_module, "write_csv", failing_csv)
    with pytest.raises(KeyboardInterrupt if failure is KeyboardInterrupt else InputError):
        record_golden(_shifted(0.5), out, command="new")
    assert _tree(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tower_inspection"]


def test_an_update_replaces_the_recording_and_keeps_the_users_files(tmp_path: Path) -> None:
    out = record_golden(synthetic_run(), tmp_path / "tower_inspection", command="old")
    (out / "NOTES.md").write_text("the user's own file\n")
    (out / "tolerance.yaml").write_text("metrics: {human_rmse_m: {abs: 0.5}}\n")
    old_csv = (out / "trajectories" / "uav1.csv").read_bytes()
    record_golden(_shifted(0.5), out, command="new")
    assert (out / "NOTES.md").read_text() == "the user's own file\n"
    assert (out / "tolerance.yaml").read_text() == "metrics: {human_rmse_m: {abs: 0.5}}\n"
    assert (out / "trajectories" / "uav1.csv").read_bytes() != old_csv
    assert '"command": "new"' in (out / "provenance.json").read_text()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tower_inspection"]


def test_a_ctrl_c_while_the_golden_is_written_waits_for_the_swap_then_stops(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """One Ctrl-C (or SIGTERM) inside the write is not dropped and does not cut it: the golden is
    wholly the new one, then the update stops with that signal (exit 130 / 143)."""
    out = record_golden(synthetic_run(), tmp_path / "tower_inspection", command="old")

    def signalled_csv(path: Path, t_s: np.ndarray, p_m: np.ndarray) -> None:
        if path.stem == "uav1":
            os.kill(os.getpid(), signal.SIGTERM)
        write_csv(path, t_s, p_m)

    monkeypatch.setattr(golden_module, "write_csv", signalled_csv)
    with pytest.raises(Stopped) as stopped:
        record_golden(_shifted(0.5), out, command="new")
    assert stopped.value.signum == signal.SIGTERM
    assert '"command": "new"' in (out / "provenance.json").read_text()
    assert compare_to_golden(_shifted(0.5), out).failures == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tower_inspection"]


def test_a_killed_updates_copies_are_no_goldens_and_the_next_update_removes_them(tmp_path: Path) -> None:
    out = record_golden(synthetic_run(), tmp_path / "tower_inspection", command="old")
    gone_pid = 2**22 + 12345  # above Linux's default pid_max: no such process
    for kind in ("new", "old"):
        shutil.copytree(out, tmp_path / f".tower_inspection.{kind}-{gone_pid}")
    assert list_goldens(tmp_path) == [out]
    record_golden(_shifted(0.5), out, command="new")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tower_inspection"]


def test_an_update_refuses_a_golden_whose_tolerances_do_not_read_before_its_run(
    golden: Path, tmp_path: Path
) -> None:
    """The update keeps tolerance.yaml as it is: a typo in it would be kept, and fail the next check."""
    g = tmp_path / "tower_inspection"
    shutil.copytree(golden, g)
    golden_module.check_golden_writable(g)
    (g / "tolerance.yaml").write_text("trajectorys: {}\n")
    with pytest.raises(InputError, match="trajectorys: unknown key"):
        golden_module.check_golden_writable(g)
    golden_module.check_golden_writable(tmp_path / "new_golden")  # none yet: nothing to keep


def test_a_misspelt_trajectory_in_the_tolerances_is_refused(golden: Path, tmp_path: Path) -> None:
    """`uav9:` for `uav1:` left uav1 on the defaults and bounded nothing, silently."""
    g = tmp_path / "tower_inspection"
    shutil.copytree(golden, g)
    text = (g / "tolerance.yaml").read_text()
    assert "  uav1: {" in text
    (g / "tolerance.yaml").write_text(text.replace("  uav1: {", "  uav9: {"))
    with pytest.raises(
        InputError, match=r"trajectories\.uav9: the golden has no trajectories/uav9\.csv \(a misspelt name"
    ):
        load_golden(g)


def test_provenance_names_the_cpu_and_the_libraries_of_the_arithmetic(golden: Path) -> None:
    """What a re-recording that only rewrites last digits needs to be told from a change."""
    import json

    import numba

    prov = json.loads((golden / "provenance.json").read_text())
    assert prov["libraries"]["numba"] == numba.__version__
    assert set(prov["libraries"]) == {"numba", "mujoco", "scipy", "filterpy", "opencv-python-headless"}
    assert isinstance(prov["cpu"], str) and prov["cpu"]
    if Path("/proc/cpuinfo").is_file():
        assert "(flags " in prov["cpu"]


def test_the_check_says_what_differs_from_the_goldens_scenario(golden: Path) -> None:
    """Not only that the resolved scenario differs: which keys, golden -> run; a key that this
    version resolves to its default on both sides (one added since the recording) is no
    difference."""
    import dataclasses

    from dvnfc_cli.score.golden import scenario_diff_note

    run = synthetic_run()
    assert compare_to_golden(run, golden).scenario_diff == []
    sc = dataclasses.replace(
        run.scenario,
        seed=7,
        controller=dataclasses.replace(run.scenario.controller, standoff_m=6.5),
    )
    check = compare_to_golden(dataclasses.replace(run, scenario=sc), golden)
    assert check.scenario_changed
    assert check.scenario_diff == ["controller.standoff_m: 5.0 -> 6.5", "seed: 0 -> 7"]
    assert scenario_diff_note(check.scenario_diff) == (
        "note: the resolved scenario differs from the golden's: "
        "controller.standoff_m: 5.0 -> 6.5; seed: 0 -> 7"
    )
    assert scenario_diff_note([f"k{i}: 0 -> 1" for i in range(6)]).endswith("k3: 0 -> 1 (and 2 more)")


def test_a_directory_that_is_not_a_golden_is_told_what_it_lacks(golden: Path, tmp_path: Path) -> None:
    g = tmp_path / "tower_inspection"
    shutil.copytree(golden, g)
    (g / "metrics.json").unlink()
    with pytest.raises(InputError, match=r"not a golden directory: it has no metrics\.json \("):
        load_golden(g)
    shutil.rmtree(g / "trajectories")
    with pytest.raises(InputError, match=r"it has no metrics\.json and no trajectories/ \("):
        load_golden(g)


def test_an_interrupted_update_says_which_goldens_it_rewrote(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ctrl-C during the second of two re-recordings: the error line (and --json's list) name the
    golden already rewritten, and the one left as it was; a stop while a golden is being written
    (it is swapped in whole, then the update stops) counts it as rewritten."""
    from dvnfc_cli.commands import golden as golden_cmd
    from dvnfc_cli.errors import Interrupted, RunInterrupted

    def fake_run(st: object, run_dir: Path, extra: object, progress: bool) -> dict[str, object]:
        if run_dir.name == "team_of_two":
            raise RunInterrupted({"partial": True})
        return {"seed": 0, "failures": []}

    def fake_record(run_dir: Path, gdir: Path, **kw: object) -> Path:
        gdir.mkdir(parents=True, exist_ok=True)
        (gdir / "provenance.json").write_text(json.dumps({"command": kw["command"]}))
        return gdir

    monkeypatch.setattr(golden_cmd, "_run", fake_run)
    monkeypatch.setattr(golden_cmd.g, "record_golden", fake_record)
    root = tmp_path / "golden"
    with pytest.raises(Interrupted) as info:
        golden_cmd.update_goldens(["climb_only", "team_of_two"], golden_root=root, out_root=tmp_path / "o")
    assert str(info.value) == (
        f"golden update interrupted: 1 of 2 goldens rewritten ({root / 'climb_only'}); "
        f"{root / 'team_of_two'} was left as it was"
    )
    assert [d["scenario"] for d in info.value.partial_summary] == ["climb_only"]  # type: ignore[union-attr]

    def record_then_stop(run_dir: Path, gdir: Path, **kw: object) -> Path:
        fake_record(run_dir, gdir, command="new")
        raise Stopped()

    monkeypatch.setattr(golden_cmd, "_run", lambda *a: {"seed": 0, "failures": []})
    monkeypatch.setattr(golden_cmd.g, "record_golden", record_then_stop)
    with pytest.raises(Interrupted, match=r"1 of 2 goldens rewritten \(.*climb_only\)"):
        golden_cmd.update_goldens(["climb_only", "team_of_two"], golden_root=root, out_root=tmp_path / "o")
