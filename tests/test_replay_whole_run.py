"""A replay of a simulation's log is judged against the whole run: a log that stops before its
scenario's end (the simulation was killed: a complete MCAP without summary.json) does not pass,
and neither does a truncated one; the bound is the scenario's duration, not the span that could
be read. Damage only in the MCAP's summary section (after DataEnd) loses no message: the replay
is complete, with a note. The logs are `datasets/tower_10s/run.mcap` (10 s, rendered) cut here."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from mcap_rewrite import rewrite_mcap
from typer.testing import CliRunner

from dvnfc_cli.cli import app

runner = CliRunner()
DATASET = Path(__file__).resolve().parents[1] / "datasets" / "tower_10s" / "run.mcap"
CUT_S = 2.0


def first_seconds(src: Path, dst: Path, until_s: float) -> Path:
    """A complete MCAP of the messages of `src` logged before `until_s` (what a SIGKILLed
    simulation's writer leaves), with all of its metadata."""
    return rewrite_mcap(src, dst, keep_log_time=lambda t_ns: t_ns < until_s * 1e9)


def data_end_offset(path: Path) -> int:
    """Byte offset just past the DataEnd record (where the summary section starts)."""
    with path.open("rb") as f:
        footer_start = path.stat().st_size - 8 - 29  # magic; footer: op, length, 8 + 8 + 4 bytes
        f.seek(footer_start + 1 + 8)
        summary_start = int.from_bytes(f.read(8), "little")
    assert summary_start > 0
    return summary_start


@pytest.fixture(scope="module")
def short_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return first_seconds(DATASET, tmp_path_factory.mktemp("short") / "run.mcap", CUT_S)


def replay(log: Path, out: Path) -> tuple[int, dict, str]:
    code, summary, err, _out = replay_text(log, out)
    return code, summary, err


def replay_text(log: Path, out: Path) -> tuple[int, dict, str, str]:
    result = runner.invoke(app, ["replay", "bag", str(log), "--out", str(out), "--force"])
    return result.exit_code, json.loads((out / "summary.json").read_text()), result.stderr, result.stdout


def test_a_killed_simulations_log_replays_but_does_not_pass(short_log: Path, tmp_path: Path) -> None:
    code, summary, _, text = replay_text(short_log, tmp_path / "r")
    assert code == 1  # the replay worked; the run it replays did not reach its end
    assert "FAIL duration_s" in text  # said under the metric table, which has no such row
    assert summary["partial"] is True and summary["pass"] is False
    assert summary["partial_reason"].startswith("the log ends at 1.9")
    (fail,) = [f for f in summary["failures"] if f["metric"] == "duration_s"]
    assert fail["bound"].startswith(">= 10 (")  # the scenario's duration, not the span read
    assert fail["excess"] == pytest.approx(10.0 - fail["value"])
    assert summary["camera"] == "rendered"  # the simulation's camera, from the log's metadata
    # score of the replay says the same reason (it is not an interrupted run)
    scored = runner.invoke(app, ["score", str(tmp_path / "r"), "--json"])
    assert scored.exit_code == 1
    doc = json.loads(scored.stdout)
    assert doc["partial"] is True and doc["partial_reason"] == summary["partial_reason"]


def test_damage_after_data_end_loses_nothing(short_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "summary_cut.mcap"
    data = short_log.read_bytes()
    cut.write_bytes(data[: data_end_offset(short_log) + 20])  # into the summary section
    code, summary, err = replay(cut, tmp_path / "cut")
    _code, whole, _ = replay(short_log, tmp_path / "whole")
    assert code == 1 and summary["partial_reason"] == whole["partial_reason"]  # not "could not be read"
    assert "the summary section is damaged" in err and "every message before it was read" in err
    for key in ("steps", "frames", "detections", "human_rmse_m"):
        assert summary["metrics"][key] == whole["metrics"][key]


def test_a_truncated_simulation_log_is_bounded_by_its_scenario(short_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "half.mcap"
    data = short_log.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    code, summary, err = replay(cut, tmp_path / "half")
    assert code == 2 and "truncated/corrupt" in err
    assert summary["partial"] is True and summary["partial_reason"] == "the log could not be read to its end"
    (fail,) = summary["failures"]
    assert fail["bound"] == ">= 10 (the log could not be read to its end)"
    assert fail["excess"] > 8.0
