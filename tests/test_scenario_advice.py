"""Advice on valid scenarios that will likely not do what was meant (dvnfc_cli.scenario_advice)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from dvnfc_cli.cli import app
from dvnfc_cli.commands.scenarios import validate_files, validation_to_json
from dvnfc_cli.scenario import default_scenario_path, list_scenarios, load_scenario
from dvnfc_cli.scenario_advice import advise

DEFAULT = default_scenario_path()


def test_the_corpus_gets_no_advice() -> None:
    infos = list_scenarios()
    assert len(infos) >= 10
    for info in infos:
        assert advise(load_scenario(info.path)) == (), info.path


@pytest.mark.parametrize(
    ("overrides", "field", "words"),
    [
        (
            ["controller.standoff_m=21"],
            "controller.standoff_m",
            "21 m is not inside camera.max_depth_m (20 m)",
        ),
        (["camera.max_depth_m=5"], "controller.standoff_m", "5 m is not inside camera.max_depth_m (5 m)"),
    ],
)
def test_a_likely_slip_is_named_by_its_field(overrides: list[str], field: str, words: str) -> None:
    (advice,) = advise(load_scenario(DEFAULT, overrides))
    assert advice.field == field and words in advice.message
    assert advice.line("s.yaml").startswith(f"s.yaml: {field}: ")


@pytest.mark.parametrize(
    "overrides",
    [["controller.standoff_m=19.9"], ["camera.max_depth_m=5.01"], ["duration_s=1"]],
)
def test_just_inside_the_limits_there_is_nothing_to_say(overrides: list[str]) -> None:
    assert advise(load_scenario(DEFAULT, overrides)) == ()


def test_validate_says_ok_and_warns_on_stderr(tmp_path: Path) -> None:
    path = tmp_path / "far.yaml"
    path.write_text(DEFAULT.read_text() + "\ncamera: {max_depth_m: 4.0}\n")
    checks = validate_files([path, DEFAULT])
    assert [c.error for c in checks] == [None, None]
    assert len(checks[0].warnings()) == 1 and checks[1].warnings() == []
    assert validation_to_json(checks)[0]["warnings"] == checks[0].warnings()
    result = CliRunner().invoke(app, ["scenarios", "validate", str(path)])
    assert result.exit_code == 0, result.output
    assert result.stdout.strip() == f"ok   {path}"
    (line,) = result.stderr.splitlines()
    assert line.startswith(f"dvnfc: warning: {path}: controller.standoff_m: 5 m is not inside")


def test_simulate_warns_once_it_has_started(tmp_path: Path) -> None:
    out = tmp_path / "run"
    argv = ["simulate", "--camera", "geometric", "--duration", "1", "--out", str(out), "--json"]
    result = CliRunner().invoke(app, [*argv, "--set", "camera.max_depth_m=4"])
    assert result.exit_code in (0, 1), result.output  # a 1 s run may miss its expectations
    assert [ln for ln in result.stderr.splitlines() if ln.startswith("dvnfc: warning: ")] == [
        f"dvnfc: warning: {DEFAULT}: controller.standoff_m: 5 m is not inside camera.max_depth_m "
        "(4 m): from the formation the worker reads no depth, so his detections cannot be placed"
    ]
    assert (out / "summary.json").is_file()
    # a start-up that fails says its error alone
    again = CliRunner().invoke(app, [*argv, "--set", "camera.max_depth_m=4"])
    assert again.exit_code == 2 and len(again.stderr.splitlines()) == 1, again.stderr
    assert again.stderr.startswith(f"dvnfc: error: {out}")


@pytest.mark.slow  # a sweep of four short runs
def test_a_sweep_warns_once_per_configuration_that_needs_it(tmp_path: Path) -> None:
    argv = ["sweep", "tower_inspection", "--camera", "geometric", "--duration", "0.5", "--seeds", "0:2"]
    argv += ["--grid", "controller.standoff_m=5,21", "--out", str(tmp_path / "sweep"), "--json"]
    result = CliRunner().invoke(app, argv)
    assert result.exit_code in (0, 1), result.output  # 0.5 s runs miss their expectations
    warnings = [ln for ln in result.stderr.splitlines() if ln.startswith("dvnfc: warning: ")]
    assert len(warnings) == 1, result.stderr  # the 21 m configuration, not per seed
    assert ": controller.standoff_m: 21 m is not inside camera.max_depth_m (20 m)" in warnings[0]
    assert warnings[0].endswith("(--grid controller.standoff_m=21.0)")


def test_validate_json_is_one_document_with_errors_and_warnings(tmp_path: Path) -> None:
    far = tmp_path / "far.yaml"
    far.write_text(DEFAULT.read_text() + "\ncamera: {max_depth_m: 4.0}\n")
    bad = tmp_path / "bad.yaml"
    bad.write_text(DEFAULT.read_text().replace("seed: 0", "seed: -1"))
    result = CliRunner().invoke(app, ["scenarios", "validate", str(far), str(bad), "--json"])
    assert result.exit_code == 2
    doc = json.loads(result.stdout)
    assert [(d["valid"], d["field"], len(d["warnings"])) for d in doc] == [
        (True, None, 1),
        (False, "seed", 0),
    ]
    assert doc[0]["warnings"][0].startswith(f"{far}: controller.standoff_m: ")
    assert result.stderr.splitlines() == [  # in file order
        f"dvnfc: warning: {doc[0]['warnings'][0]}",
        f"dvnfc: error: {doc[1]['error']}",
    ]
