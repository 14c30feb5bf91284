"""Audit of `dvnfc replay bag --closed-loop` and of the Replayer API as a notebook uses it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from bag_builders import write_ros2
from cli_run import dvnfc, short_default_run

from dvnfc_cli.errors import BagError
from dvnfc_cli.replay import Replayer

SCENARIOS = Path(__file__).resolve().parents[1] / "scenarios"


@pytest.fixture(scope="module")
def geo_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return short_default_run(tmp_path_factory.mktemp("cl") / "run", 1.5) / "run.mcap"


def _one_error_line(code: int, err: str, *words: str) -> None:
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0]


def test_closed_loop_refuses_to_replace_its_source(geo_log: Path) -> None:
    code, _out, err = dvnfc(
        "replay", "bag", str(geo_log), "--closed-loop", "--out", str(geo_log.parent), "--force"
    )
    _one_error_line(code, err, "being replayed")
    assert geo_log.exists()


@pytest.mark.parametrize(
    ("args", "word"),
    [
        (("--from", "0.5"), "--from"),
        (("--to", "-1"), "--to"),
        (("--topics", "map.yaml"), "--topics"),
    ],
)
def test_closed_loop_options_it_cannot_honour_are_refused(
    geo_log: Path, tmp_path: Path, args: tuple[str, ...], word: str
) -> None:
    out = tmp_path / "o"
    code, _o, err = dvnfc("replay", "bag", str(geo_log), "--closed-loop", *args, "--out", str(out))
    _one_error_line(code, err, word)
    assert not out.exists()


def test_closed_loop_scenario_with_other_uavs_is_bad_input(geo_log: Path, tmp_path: Path) -> None:
    code, _o, err = dvnfc(
        "replay", "bag", str(geo_log), "--closed-loop", "--scenario", str(SCENARIOS / "team_of_two.yaml"),
        "--out", str(tmp_path / "o"),
    )  # fmt: skip
    _one_error_line(code, err, "team_of_two.yaml", "uavs")


def test_closed_loop_matching_scenario_keeps_the_log_length_and_writes_trace_and_mode(
    geo_log: Path, tmp_path: Path
) -> None:
    out, trace = tmp_path / "o", tmp_path / "t.jsonl"
    scenario = str(SCENARIOS / "tower_inspection.yaml")
    args = ["--scenario", scenario, "--to", "1.0", "--trace", str(trace), "--out", str(out), "--json"]
    code, stdout, err = dvnfc("replay", "bag", str(geo_log), "--closed-loop", *args)
    summary = json.loads((out / "summary.json").read_text())
    assert code == (0 if summary["pass"] else 1), err  # judged like simulate: 1 on a missed expect
    assert summary["mode"] == "closed-loop" and summary["source"] == str(geo_log)
    assert summary["duration_s"] == pytest.approx(1.0)
    assert json.loads(stdout)["mode"] == "closed-loop"
    lines = [json.loads(x) for x in trace.read_text().splitlines()]
    assert lines and {r["uav"] for r in lines} == {"uav1", "uav2", "uav3"}
    assert max(r["t_ns"] for r in lines) <= 1_000_000_000


def test_closed_loop_with_a_scenario_moves_the_worker_as_the_log_recorded_him(
    geo_log: Path, tmp_path: Path
) -> None:
    """--scenario gives the world, UAVs and stack; the worker is the log's (issue 4: his motion
    from the log's ground truth), not the file's human block."""
    text = (SCENARIOS / "tower_inspection.yaml").read_text()
    moved = text.replace(
        "- {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}", "- {t_s: 0.0, position_m: [1.0, 0.5, 0.0]}"
    )
    moved = moved.replace(
        "- {t_s: 10.0, position_m: [0.0, 0.0, 0.0]}", "- {t_s: 10.0, position_m: [1.0, 0.5, 0.0]}"
    )
    assert moved != text
    scenario = tmp_path / "tower_inspection.yaml"
    scenario.write_text(moved)
    out = tmp_path / "o"
    code, _o, err = dvnfc(
        "replay", "bag", str(geo_log), "--closed-loop", "--scenario", str(scenario), "--out", str(out)
    )
    assert code in (0, 1), err
    assert f"the worker moves as {geo_log} recorded him, not as {scenario}'s human block says" in err
    recorded = (geo_log.parent / "trajectories" / "human_gt.tum").read_text()
    assert (out / "trajectories" / "human_gt.tum").read_text() == recorded
    # a --set of the worker says where he is: no note that he moves as recorded
    out2 = tmp_path / "o2"
    argv = ["--closed-loop", "--scenario", str(scenario), "--set", "human.path[0].position_m=[3, 3, 0]"]
    code, _o, err = dvnfc("replay", "bag", str(geo_log), *argv, "--out", str(out2))
    assert code in (0, 1), err
    assert "recorded him" not in err


def test_closed_loop_of_a_foreign_bag_is_refused(tmp_path: Path) -> None:
    import test_audit_bags as t

    bag = write_ros2(tmp_path / "bag", t._camera())
    code, _o, err = dvnfc("replay", "bag", str(bag), "--closed-loop", "--out", str(tmp_path / "o"))
    _one_error_line(code, err, "is not a dvnfc log", "dvnfc simulate SCENARIO")
    with pytest.raises(BagError, match="no such file"):
        Replayer(tmp_path / "missing.mcap")
    with Replayer(bag) as rp:
        assert rp.scenario is None and rp.uav_ids == ["uav1"]
        assert sum(1 for _ in rp) == t.N


def test_replayer_iterates_once_and_closes_cleanly(geo_log: Path) -> None:
    with Replayer(geo_log) as rp:
        first = rp.step()
        assert first is not None
        rest = sum(1 for _ in rp)  # goes on from step(), does not start the log again
        frames = rp.counters.frames
        assert rest + 1 == frames
        assert rp.step() is None and rp.step() is None
        assert sum(1 for _ in rp) == 0 and rp.counters.frames == frames
    with pytest.raises(ValueError, match="closed"):
        rp.step()
    rp.close()  # again: nothing
    rp2 = Replayer(geo_log)  # reopened, without `with`
    assert rp2.step() is not None
    rp2.close()  # in the middle: the reader thread stops
    rp2.close()
    with pytest.raises(ValueError, match="closed"):
        next(iter(rp2))
    assert "context manager" in (Replayer.__doc__ or "")


def test_closed_loop_of_another_projects_bag_is_refused(tmp_path: Path) -> None:
    """`--closed-loop --scenario` on a bag without a scenario ran the whole scenario and used
    nothing of the bag (a warning, then a 130 s simulation): it is one line and exit 2."""
    from dvnfc_cli.io import rosmsg as rm
    from dvnfc_cli.records import Odometry

    odom = [
        (
            "/uav1/odom",
            t,
            rm.odometry_msg(
                Odometry(
                    t, [0, 0, 2.0], [0, 0, 0, 1.0], [0, 0, 0], [[0.01, 0, 0], [0, 0.01, 0], [0, 0, 0.01]]
                ),
                uav_id="uav1",
            ),
        )
        for t in range(1, 10**9, 10**8)
    ]
    bag = write_ros2(tmp_path / "bag", odom)
    scenario = SCENARIOS / "tower_inspection.yaml"
    out = tmp_path / "cl"
    code, _o, err = dvnfc(
        "replay",
        "bag",
        str(bag),
        "--closed-loop",
        "--scenario",
        str(scenario),
        "--to",
        "0.2",
        "--out",
        str(out),
    )
    _one_error_line(code, err, str(bag), "is not a dvnfc log", f"dvnfc simulate {scenario}")
    assert not out.exists()


def test_closed_loop_ids_changed_by_set_are_refused_like_a_scenarios(geo_log: Path, tmp_path: Path) -> None:
    """--closed-loop re-simulates the log's UAVs: a --set that renames or adds one is refused as a
    --scenario with other ids is (it re-simulated UAVs that are not in the log)."""
    for override in ("uavs[0].id=uav7", "uavs[3]={id: uav4, start_m: [5.0, -5.0, 0.2]}"):
        out = tmp_path / "ids"
        code, _o, err = dvnfc(
            "replay", "bag", str(geo_log), "--closed-loop", "--set", override, "--out", str(out)
        )
        _one_error_line(code, err, "uavs:", "are not the log's", "(from --set)")
        assert not out.exists()


def test_an_interrupted_closed_loop_writes_the_trace_of_what_ran(
    geo_log: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Ctrl-C: the trace holds the partial run's stack steps (it was empty, or kept an older
    run's lines, while the summary said partial)."""
    from dvnfc_cli.commands.replay import ReplayRequest, run_closed_loop
    from dvnfc_cli.errors import RunInterrupted
    from dvnfc_cli.sim.loop import Simulation

    camera = Simulation._camera
    calls = {"n": 0}

    def stop_after_30(self: Simulation, *args: object) -> None:
        camera(self, *args)  # type: ignore[arg-type]
        calls["n"] += 1
        if calls["n"] == 30:  # 10 camera ticks of 3 UAVs: as if Ctrl-C came then
            self.stop_requested = True

    monkeypatch.setattr(Simulation, "_camera", stop_after_30)
    trace = tmp_path / "trace.jsonl"
    trace.write_text('{"stale": true}\n')
    out = tmp_path / "partial"
    with pytest.raises(RunInterrupted):
        run_closed_loop(ReplayRequest(bag=geo_log, out_dir=out, trace=trace))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["partial"] is True and summary["mode"] == "closed-loop"
    lines = [json.loads(x) for x in trace.read_text().splitlines()]
    assert len(lines) == 30 and "stale" not in lines[0]
    assert max(x["t_ns"] for x in lines) <= summary["duration_s"] * 1e9


def test_closed_loop_of_an_interrupted_run_re_simulates_what_its_log_holds(
    geo_log: Path, tmp_path: Path
) -> None:
    """The log of a run stopped at 0.8 s of its 1.5 s: the closed loop runs 0.8 s, not the whole
    scenario, and says so."""
    from mcap_rewrite import rewrite_mcap

    cut = rewrite_mcap(geo_log, tmp_path / "cut.mcap", keep_log_time=lambda t_ns: t_ns <= 800_000_000)
    out = tmp_path / "o"
    code, stdout, err = dvnfc("replay", "bag", str(cut), "--closed-loop", "--out", str(out), "--json")
    assert code in (0, 1), err
    assert "ends at 0.8 s of its 1.5 s (an interrupted run)" in err
    assert json.loads(stdout)["duration_s"] == pytest.approx(0.8)
