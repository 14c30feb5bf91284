"""`dvnfc compare`: variants and ablations, the statistics, the verdict, the files it writes."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import pytest
import typer
from spec_contract import SPEC_METRICS
from typer.testing import CliRunner

from dvnfc_cli.cli import DvnfcGroup
from dvnfc_cli.cli_compare import register
from dvnfc_cli.commands.compare import (
    DEFAULT_ABLATIONS,
    CompareRequest,
    CompareRow,
    aggregate,
    parse_variants,
    run_compare,
    verdict,
)
from dvnfc_cli.errors import InputError, ScenarioError
from dvnfc_cli.scenario import METRIC_NAMES


def _app() -> typer.Typer:
    app = typer.Typer(cls=DvnfcGroup, add_completion=False, pretty_exceptions_enable=False)

    @app.callback()
    def _root() -> None:
        """Test root."""

    register(app)
    return app


runner = CliRunner()


# -- variants ------------------------------------------------------------------------------------


def test_variants_and_ablations_are_override_lists() -> None:
    v = parse_variants("dvnfc, rigid+fusion_off")
    assert [x.name for x in v] == ["dvnfc", "rigid+fusion_off"]
    assert v[0].overrides == ("controller.variant=dvnfc",)
    assert v[1].overrides == ("controller.variant=rigid", "fusion.enabled=false")
    both = parse_variants("paper+fusion_paper+rprop-")[0].overrides
    assert both == ("controller.variant=paper", "fusion.mode=paper", "controller.optimizer=rprop-")


def test_ablations_add_the_four_rows_once() -> None:
    names = [v.name for v in parse_variants("dvnfc,rigid,dvnfc+rprop-", ablations=True)]
    assert names[:3] == ["dvnfc", "rigid", "dvnfc+rprop-"]
    assert sorted(names[3:]) == sorted(a for a in DEFAULT_ABLATIONS if a != "dvnfc+rprop-")
    assert set(DEFAULT_ABLATIONS) == {
        "dvnfc+fusion_off",
        "dvnfc+fusion_paper",
        "dvnfc+rprop-",
        "dvnfc+irprop-",
    }
    overrides = {v.name: v.overrides for v in parse_variants("dvnfc", ablations=True)}
    assert "fusion.enabled=false" in overrides["dvnfc+fusion_off"]
    assert "fusion.mode=paper" in overrides["dvnfc+fusion_paper"]
    assert "controller.optimizer=irprop-" in overrides["dvnfc+irprop-"]


@pytest.mark.parametrize("text", ["", "fast", "dvnfc+warp", "dvnfc,dvnfc", "dvnfc,", ",rigid"])
def test_bad_variants_are_input_errors(text: str) -> None:
    with pytest.raises(InputError, match="--variants"):
        parse_variants(text)


# -- statistics and verdict ----------------------------------------------------------------------


def _row(scenario: str, variant: str, seed: int, **metrics: float | None) -> CompareRow:
    return CompareRow(scenario, variant, seed, dict(metrics), True, None, f"/x/{scenario}/{variant}/{seed}")


def test_aggregate_mean_population_std_and_nulls() -> None:
    rows = [
        _row("a", "dvnfc", 0, visibility_any=1.0, settling_time_s=2.0),
        _row("a", "dvnfc", 1, visibility_any=0.5, settling_time_s=None),
        _row("a", "dvnfc", 2, visibility_any=0.9, settling_time_s=4.0),
        _row("a", "rigid", 0, visibility_any=0.2, settling_time_s=None),
    ]
    g = {x.variant: x for x in aggregate(rows, ["visibility_any", "settling_time_s"])}
    mean, std, n = g["dvnfc"].stats["visibility_any"]  # type: ignore[misc]
    assert mean == pytest.approx(0.8) and n == 3
    assert std == pytest.approx(math.sqrt(((0.2) ** 2 + 0.3**2 + 0.1**2) / 3))  # population
    assert g["dvnfc"].stats["settling_time_s"] == (3.0, 1.0, 2)  # the null run left out
    assert g["rigid"].stats["settling_time_s"] is None
    assert g["dvnfc"].runs == 3 and g["rigid"].runs == 1


def test_verdict_rules() -> None:
    rows = [
        # tied visibility, lower RMSE: strictly better
        _row("s1", "dvnfc", 0, visibility_any=1.0, human_rmse_m=0.05),
        _row("s1", "rigid", 0, visibility_any=1.0, human_rmse_m=0.08),
        # equal to the table's precision: at least as good, not strictly
        _row("s2", "dvnfc", 0, visibility_any=0.9991, human_rmse_m=0.0501),
        _row("s2", "rigid", 0, visibility_any=0.9994, human_rmse_m=0.0504),
        # better visibility, worse RMSE: not at least as good
        _row("s3", "dvnfc", 0, visibility_any=1.0, human_rmse_m=0.2),
        _row("s3", "rigid", 0, visibility_any=0.9, human_rmse_m=0.1),
        # open ground: not part of the verdict
        _row("s4", "dvnfc", 0, visibility_any=0.1, human_rmse_m=9.0),
        _row("s4", "rigid", 0, visibility_any=1.0, human_rmse_m=0.1),
    ]
    ver = verdict(aggregate(rows, ["visibility_any", "human_rmse_m"]), {"s1": True, "s2": True, "s3": True})
    assert ver is not None
    by = {r["scenario"]: r for r in ver["scenarios"]}
    assert set(by) == {"s1", "s2", "s3"}
    assert by["s1"]["at_least_as_good"] and by["s1"]["strictly_better"]
    assert by["s2"]["at_least_as_good"] and not by["s2"]["strictly_better"]
    assert not by["s3"]["at_least_as_good"] and not by["s3"]["strictly_better"]
    assert (ver["at_least_as_good"], ver["strictly_better"], ver["of"]) == (2, 1, 3)
    assert ver["claim_holds"] is False
    assert verdict(aggregate(rows[:1], ["visibility_any", "human_rmse_m"]), {"s1": True}) is None


# -- the command ---------------------------------------------------------------------------------


def _scenario(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.yaml"
    path.write_text(
        "name: tiny\n"
        "duration_s: 30.0\n"
        "world:\n  obstacles: [{center_m: [6.0, 4.0, 1.0], half_size_m: [1.0, 1.0, 1.0]}]\n"
        "human:\n  path:\n    - {t_s: 0.0, position_m: [0.0, 0.0, 0.0]}\n"
        "    - {t_s: 2.0, position_m: [0.0, 0.0, 0.0]}\n    - {t_s: 10.0, position_m: [4.0, 0.0, 0.0]}\n"
        "uavs:\n  - {id: uav1, start_m: [-4.0, -3.0, 0.2]}\n  - {id: uav2, start_m: [-4.0, 3.0, 0.2]}\n"
        "expect: {collisions_max: 0}\n"
    )
    return path


@pytest.mark.slow
def test_tiny_compare_writes_spec_csv_and_markdown(tmp_path: Path) -> None:
    out = tmp_path / "cmp"
    args = ["compare", str(_scenario(tmp_path)), "--variants", "dvnfc,rigid", "--seeds", "0"]
    args += ["--set", "duration_s=5", "--workers", "1", "--out", str(out)]
    result = runner.invoke(_app(), args)
    assert result.exit_code == 0, result.output
    with (out / "compare.csv").open() as fh:
        table = list(csv.reader(fh))
    header, rows = table[0], table[1:]
    assert header[:3] == ["scenario", "variant", "seed"]
    assert header[3:-2] == list(METRIC_NAMES)  # every metric name of summary.json, in its order
    assert header[-2:] == ["pass", "error"]
    assert set(SPEC_METRICS) <= set(header)
    assert [(r[0], r[1], r[2]) for r in rows] == [("tiny", "dvnfc", "0"), ("tiny", "rigid", "0")]
    # each row is its run's summary.json
    for r in rows:
        summary = json.loads((out / "runs" / "tiny" / r[1] / "seed-0" / "summary.json").read_text())
        assert summary["duration_s"] == pytest.approx(5.0)
        assert r[-2:] == [str(summary["pass"]).lower(), ""]
        for name, cell in zip(header[3:-2], r[3:-2], strict=True):
            value = summary["metrics"].get(name)
            assert cell == ("" if value is None else repr(value) if isinstance(value, float) else str(value))
        scen = (out / "runs" / "tiny" / r[1] / "seed-0" / "scenario.yaml").read_text()
        assert f"variant: {r[1]}" in scen
        assert not (out / "runs" / "tiny" / r[1] / "seed-0" / "run.mcap").exists()  # no --keep-logs
    md = (out / "compare.md").read_text()
    assert "| tiny | dvnfc | 1/1 |" in md and "| tiny | rigid | 1/1 |" in md
    assert "dvnfc vs rigid" in md  # the obstacle makes it part of the verdict
    assert "tiny" in result.output and "visibility_any" in result.output  # the printed table

    # the same command again reuses both runs and writes the same CSV
    before = (out / "compare.csv").read_text()
    again = runner.invoke(_app(), [*args, "--json"])
    assert again.exit_code == 0, again.output
    doc = json.loads(again.output)
    assert (doc["jobs"], doc["skipped"], doc["ran"]) == (2, 2, 0)
    assert (out / "compare.csv").read_text() == before


def test_bad_input_exits_2_before_running(tmp_path: Path) -> None:
    scen = str(_scenario(tmp_path))
    out = tmp_path / "cmp"
    for extra, needle in (
        (["--variants", "dvnfc,warp"], "--variants"),
        (["--seeds", "3:1"], "--seeds"),
        (["--set", "controller.standof_m=4"], "standof_m"),
    ):
        result = runner.invoke(_app(), ["compare", scen, *extra, "--out", str(out)])
        assert result.exit_code == 2, result.output
        assert needle in result.stderr and "Traceback" not in result.output
    assert not (out / "compare.csv").exists()
    with pytest.raises(ScenarioError):
        run_compare(CompareRequest(scenarios=(scen,), overrides=("duration_s=-1",), out_dir=out))


def test_variants_that_are_the_same_run_are_refused(tmp_path: Path) -> None:
    """dvnfc+irprop+ is dvnfc (iRPROP+ is the default optimizer): two rows of one run."""
    from dvnfc_cli.commands.compare import CompareRequest, build_jobs

    req = CompareRequest(scenarios=("team_of_two",), camera="geometric", duration_s=2.0)
    variants = parse_variants("dvnfc,rigid,dvnfc+irprop+")
    with pytest.raises(InputError, match="'dvnfc\\+irprop\\+' and 'dvnfc' are the same run of team_of_two"):
        build_jobs(req, variants, (0,), tmp_path)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [(("seed=4",), "--set seed: the seed is swept with --seeds"), (("duration_s=4",), "--set duration_s")],
)
def test_a_set_that_an_option_overrides_is_refused(overrides: tuple[str, ...], message: str) -> None:
    from dvnfc_cli.commands.compare import CompareRequest, _check

    with pytest.raises(InputError, match=message):
        _check(CompareRequest(scenarios=("team_of_two",), duration_s=2.0, overrides=overrides))


def test_the_table_fits_a_narrow_terminal_and_says_what_it_left_out() -> None:
    from dvnfc_cli.commands.compare import TABLE_METRICS, GroupStats, format_table

    stats = {m: (0.123456, 0.01, 3) for m, _, _ in TABLE_METRICS}
    groups = [GroupStats("tower_inspection", v, runs=3, passed=3, stats=stats) for v in ("dvnfc", "rigid")]
    full = format_table(groups)
    assert max(len(line) for line in full.splitlines()) > 100  # every column
    narrow = format_table(groups, width=80)
    lines = narrow.splitlines()
    assert max(len(line) for line in lines[:-1]) <= 80
    assert lines[0].split()[:4] == ["scenario", "variant", "pass", "visibility_any"]
    assert lines[-1].startswith("(not shown at this width: ") and "compare.md has every column" in lines[-1]
    assert format_table(groups, width=10_000) == full
