"""A golden recorded from a scenario file outside the corpus: provenance.json's command
re-records it as typed (the file, the golden directory), its `scenario_source` is relative to
the golden directory so a check finds the file from any working directory, and the file wins
over a corpus scenario of the same name. Recording a run that fails its `expect` is said."""

from __future__ import annotations

import json
import os
import shlex
from pathlib import Path

import pytest
import yaml
from typer.testing import CliRunner

from dvnfc_cli.cli import app
from dvnfc_cli.scenario import resolve_scenario

runner = CliRunner()


@pytest.mark.slow  # a few seconds: the fast subset stays under 3 min on a slow day
def test_golden_recorded_from_a_file_is_checked_from_anywhere(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    doc = yaml.safe_load(resolve_scenario("team_of_two").read_text())
    doc["name"] = "team_of_two"  # the corpus has a scenario of this name: the file must win
    doc["world"]["tower"]["height_m"] = 9.0
    doc["expect"] = {"detections_max": 0}  # fails: the UAVs see him
    (tmp_path / "work" / "elsewhere").mkdir(parents=True)
    (tmp_path / "other").mkdir()
    (tmp_path / "work" / "elsewhere" / "mine.yaml").write_text(yaml.safe_dump(doc))
    monkeypatch.chdir(tmp_path / "work")
    args = ["elsewhere/mine.yaml", "--golden-dir", "g", "--camera", "geometric", "--duration", "2"]
    rec = runner.invoke(app, ["golden", "update", *args, "--out", "runs/u"])
    assert rec.exit_code == 0, rec.output
    warning = [ln for ln in rec.stderr.splitlines() if ln.startswith("dvnfc: warning:")]
    assert len(warning) == 1 and "fails its expect: detections:" in warning[0]
    prov = json.loads((tmp_path / "work" / "g" / "team_of_two" / "provenance.json").read_text())
    assert prov["scenario_source"] == "../../elsewhere/mine.yaml"
    cmd = shlex.split(prov["command"])
    assert cmd[:4] == ["dvnfc", "golden", "update", "elsewhere/mine.yaml"]
    assert cmd[-2:] == ["--golden-dir", "g"] and "--seed" in cmd and "--duration" in cmd
    # the recorded command, as typed from where it was recorded, re-records the same golden
    again = runner.invoke(app, ["golden", "update", *cmd[3:], "--out", "runs/u2"])
    assert again.exit_code == 0, again.output
    # checked from another directory: the file is found through the golden, not the corpus
    monkeypatch.chdir(tmp_path / "other")
    golden_root = str(tmp_path / "work" / "g")
    check = runner.invoke(app, ["golden", "check", "--golden-dir", golden_root, "--out", "c", "--json"])
    assert check.exit_code == 0, check.output
    assert json.loads(check.stdout)["checked"] == ["team_of_two"]
    ran = yaml.safe_load((tmp_path / "other" / "c" / "team_of_two" / "scenario.yaml").read_text())
    assert ran["world"]["tower"]["height_m"] == 9.0
    assert json.loads(check.stdout)["default_tolerances"] == []
    # without its tolerance.yaml the defaults apply, and the check says so
    (tmp_path / "work" / "g" / "team_of_two" / "tolerance.yaml").unlink()
    bare = runner.invoke(app, ["golden", "check", "--golden-dir", golden_root, "--out", "c1"])
    assert bare.exit_code == 0
    note = "note: the golden's tolerance.yaml is missing or sets no bound: the default tolerances apply"
    assert note in bare.stdout
    scored = runner.invoke(app, ["score", "c1/team_of_two", "--golden", golden_root, "--json"])
    assert json.loads(scored.stdout)["golden"]["default_tolerances"] is True
    # an empty one (or only comments) is the same: said, not silent
    (tmp_path / "work" / "g" / "team_of_two" / "tolerance.yaml").write_text("# nothing set yet\n")
    empty = runner.invoke(app, ["golden", "check", "--golden-dir", golden_root, "--out", "c1"])
    assert empty.exit_code == 0 and note in empty.stdout
    (tmp_path / "work" / "g" / "team_of_two" / "tolerance.yaml").unlink()
    # an error in the file names it as the user knows it, not through the golden directory
    (tmp_path / "work" / "elsewhere" / "mine.yaml").write_text(
        yaml.safe_dump({**doc, "controller": {**doc.get("controller", {}), "standoff_m": -1.0}})
    )
    bad = runner.invoke(app, ["golden", "check", "--golden-dir", golden_root, "--out", "c2"])
    assert bad.exit_code == 2
    mine = os.path.normpath(tmp_path / "work" / "elsewhere" / "mine.yaml")
    assert f"scenario {mine}: controller.standoff_m" in bad.stderr and "/../" not in bad.stderr
    # a scenario without a golden there: the hint records it there
    none = runner.invoke(app, ["golden", "check", "climb_only", "--golden-dir", golden_root])
    assert none.exit_code == 2
    assert f"(record one: dvnfc golden update climb_only --golden-dir {golden_root})" in none.stderr
    # the file gone: one line naming provenance.json and the source
    (tmp_path / "work" / "elsewhere" / "mine.yaml").unlink()
    (tmp_path / "work" / "g" / "team_of_two" / "provenance.json").write_text(
        json.dumps({**prov, "scenario_source": "../../elsewhere/gone.yaml"})
    )
    gone = runner.invoke(app, ["golden", "check", "--golden-dir", golden_root, "--out", "c2"])
    assert gone.exit_code == 2  # not the corpus namesake, which is another scenario
    (line,) = gone.stderr.strip().splitlines()
    assert "provenance.json" in line and "scenario_source: '../../elsewhere/gone.yaml'" in line
    assert not (tmp_path / "other" / "c2").exists()  # refused before any run


@pytest.mark.slow  # two short runs
def test_golden_check_of_a_file_runs_it_against_the_golden_of_its_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    doc = yaml.safe_load(resolve_scenario("team_of_two").read_text())
    doc["name"] = "my_pair"
    (tmp_path / "mine.yaml").write_text(yaml.safe_dump(doc))
    monkeypatch.chdir(tmp_path)
    rec = runner.invoke(
        app, ["golden", "update", "mine.yaml", "--camera", "geometric", "--duration", "2", "--out", "u"]
    )
    assert rec.exit_code == 0, rec.output
    assert (tmp_path / "golden" / "my_pair" / "provenance.json").is_file()
    # the file as it was given to update (not only the scenario's name) finds that golden
    same = runner.invoke(app, ["golden", "check", "mine.yaml", "--out", "c1", "--json"])
    assert same.exit_code == 0, same.output
    out = json.loads(same.stdout)
    assert out["checked"] == ["my_pair"] and out["failed"] == [] and out["scenario_changed"] == []
    # the file named is what runs: an edit of it shows against the golden
    doc["world"]["tower"]["height_m"] = 9.0
    (tmp_path / "mine.yaml").write_text(yaml.safe_dump(doc))
    edited = runner.invoke(app, ["golden", "check", "./mine.yaml", "--out", "c2", "--json"])
    assert edited.exit_code in (0, 1), edited.output  # ran: within the tolerances or not
    ran = yaml.safe_load((tmp_path / "c2" / "my_pair" / "scenario.yaml").read_text())
    assert ran["world"]["tower"]["height_m"] == 9.0
    assert json.loads(edited.stdout)["scenario_changed"] == ["my_pair"]
    # a corpus file (./scenarios) by its stem, its scenario named otherwise: the golden of its name
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "pair_file.yaml").write_text((tmp_path / "mine.yaml").read_text())
    by_stem = runner.invoke(app, ["golden", "check", "pair_file", "--out", "c3", "--json"])
    assert by_stem.exit_code == 0, by_stem.output
    assert json.loads(by_stem.stdout)["checked"] == ["my_pair"]
    # the golden's directory itself
    by_dir = runner.invoke(app, ["golden", "check", "golden/my_pair", "--out", "c4", "--json"])
    assert by_dir.exit_code == 0, by_dir.output
    assert json.loads(by_dir.stdout)["checked"] == ["my_pair"]
    # a file whose scenario has no golden, a file that is not there: one line each, exit 2
    doc["name"] = "unrecorded"
    (tmp_path / "other.yaml").write_text(yaml.safe_dump(doc))
    none = runner.invoke(app, ["golden", "check", "other.yaml"])
    assert none.exit_code == 2
    assert none.stderr.strip().splitlines() == [
        "dvnfc: error: no golden for 'unrecorded' (the scenario of other.yaml) under golden "
        "(record one: dvnfc golden update other.yaml)"
    ]
    missing = runner.invoke(app, ["golden", "check", "gone.yaml"])
    assert missing.exit_code == 2 and "gone.yaml: no such file" in missing.stderr
    assert not (tmp_path / "runs").exists()  # nothing ran


@pytest.mark.slow  # a few short geometric runs
def test_a_golden_recorded_from_a_file_through_a_link_and_by_its_name(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`golden check --golden-dir LINK` joined the recorded ../../mine.yaml to the link's path as
    text (a file that is not there, exit 2), and `golden update NAME` of a golden recorded from a
    file said it was neither a file nor a corpus scenario."""
    doc = yaml.safe_load(resolve_scenario("team_of_two").read_text())
    doc["name"] = "linked_pair"
    (tmp_path / "scen").mkdir()
    (tmp_path / "scen" / "mine.yaml").write_text(yaml.safe_dump(doc))
    (tmp_path / "deep" / "y").mkdir(parents=True)
    (tmp_path / "deep" / "y" / "glink").symlink_to(tmp_path / "gold")
    monkeypatch.chdir(tmp_path / "scen")
    opts = ["--camera", "geometric", "--duration", "2"]
    rec = runner.invoke(
        app, ["golden", "update", "mine.yaml", "--golden-dir", "../gold", *opts, "--out", "u"]
    )
    assert rec.exit_code == 0, rec.output
    (tmp_path / "wd").mkdir()
    monkeypatch.chdir(tmp_path / "wd")
    check = runner.invoke(app, ["golden", "check", "--golden-dir", "../deep/y/glink", "--out", "c", "--json"])
    assert check.exit_code == 0, check.output
    assert json.loads(check.stdout)["checked"] == ["linked_pair"]
    monkeypatch.chdir(tmp_path)
    again = runner.invoke(app, ["golden", "update", "linked_pair", "--golden-dir", "gold", "--out", "u2"])
    assert again.exit_code == 0, again.output
    ran = yaml.safe_load((tmp_path / "u2" / "linked_pair" / "scenario.yaml").read_text())
    assert ran["name"] == "linked_pair" and ran["duration_s"] == 2.0  # the golden's settings
    prov = json.loads((tmp_path / "gold" / "linked_pair" / "provenance.json").read_text())
    assert prov["scenario_source"] == "../../scen/mine.yaml"
    # `--set seed=` asks whether another seed passes: it was dropped for the recorded seed
    seed = int(prov["seed"]) + 3
    asked = ["golden", "check", "linked_pair", "--golden-dir", "gold", "--set", f"seed={seed}"]
    other = runner.invoke(app, [*asked, "--out", "c3", "--json"])
    assert other.exit_code in (0, 1), other.output
    assert json.loads(other.stdout)["scenario_diff"]["linked_pair"] == [f"seed: {prov['seed']} -> {seed}"]
    assert yaml.safe_load((tmp_path / "c3" / "linked_pair" / "scenario.yaml").read_text())["seed"] == seed
    unknown = runner.invoke(app, ["golden", "update", "nobody", "--golden-dir", "gold"])
    assert unknown.exit_code == 2 and "not a file and not a scenario of the corpus" in unknown.stderr
