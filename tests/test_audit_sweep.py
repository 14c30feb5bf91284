"""Audit of `dvnfc sweep`, `dvnfc compare` and `dvnfc golden check|update`: bad input is one exit-2
line before anything runs, ablation names that end in `+` parse, a scenario given twice is refused,
and nothing silently runs something else than asked (a seed given twice, an overflowing timeout)."""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import time
from pathlib import Path

import pytest
from cli_run import dvnfc
from sweep_cli import read_csv

from dvnfc_cli.commands.compare import CompareRequest, _results, parse_variants
from dvnfc_cli.commands.compare import build_jobs as compare_jobs
from dvnfc_cli.commands.golden import settings_for, update_goldens
from dvnfc_cli.commands.sweep import SweepRequest, run_sweep
from dvnfc_cli.errors import InputError, ScenarioError
from dvnfc_cli.scenario import resolve_scenario
from dvnfc_cli.sweep.executors import CRASHED, LocalExecutor
from dvnfc_cli.sweep.plan import build_jobs, parse_grid, parse_seeds
from dvnfc_cli.sweep.worker import _deadline

# -- sweep ---------------------------------------------------------------------------------------


def _jobs(tmp_path: Path, **kw: object) -> list:  # type: ignore[type-arg]
    args: dict[str, object] = {
        "seeds": None,
        "grid": (),
        "overrides": (),
        "camera": "geometric",
        "images": "none",
        "duration_s": 1.0,
        "timeout_s": None,
        "out_dir": tmp_path,
    }
    args.update(kw)
    return build_jobs(["team_of_two"], **args)  # type: ignore[arg-type]


def test_many_seeds_parse_in_linear_time() -> None:
    t0 = time.perf_counter()
    assert len(parse_seeds("0:20000")) == 20000
    assert time.perf_counter() - t0 < 1.0


def test_seeds_run_in_ascending_order(tmp_path: Path) -> None:
    assert [j.seed for j in _jobs(tmp_path, seeds=parse_seeds("5,1,3"))] == [1, 3, 5]


def test_seed_and_duration_in_two_places_are_refused(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="--set seed: the seed is swept with --seeds"):
        _jobs(tmp_path, seeds=(0, 1), overrides=("seed=3",))
    with pytest.raises(InputError, match="--grid duration_s: the duration is also given with --duration"):
        _jobs(tmp_path, grid=parse_grid(["duration_s=1,2"]))
    assert len(_jobs(tmp_path, overrides=("seed=3",))) == 1  # without --seeds, --set seed is the seed


def test_an_error_caused_by_a_grid_key_names_the_grid_not_set(tmp_path: Path) -> None:
    with pytest.raises(ScenarioError) as err:
        _jobs(tmp_path, seeds=(0,), grid=parse_grid(["uavs[2].start_m=[-4, -3, 0.2]"]))
    text = str(err.value)
    assert "uavs[2].id" in text and "(after --grid uavs[2].start_m, --duration, --seeds)" in text


@pytest.mark.parametrize(
    ("field", "value", "needle"),
    [
        ("timeout_s", float("inf"), "--timeout-s must be a finite number"),
        ("duration_s", float("inf"), "--duration must be a finite number"),
    ],
)
def test_non_finite_times_are_bad_input(tmp_path: Path, field: str, value: float, needle: str) -> None:
    req = SweepRequest(scenarios=("blue_uniform",), out_dir=tmp_path / "s", camera="geometric")
    with pytest.raises(InputError, match=needle):
        run_sweep(SweepRequest(**{**req.__dict__, field: value}))
    assert not (tmp_path / "s").exists()


def test_a_huge_timeout_is_no_timeout() -> None:
    with _deadline(1e300):  # setitimer raised OverflowError: every job "failed"
        pass


def test_the_local_pool_describes_its_real_size() -> None:
    ex = LocalExecutor(100)
    assert list(ex.run([])) == []
    assert ex.describe() == "local pool of 1 process"


# -- compare -------------------------------------------------------------------------------------


def test_ablation_names_ending_in_plus_parse() -> None:
    by = {v.name: v.overrides for v in parse_variants("dvnfc+irprop+,dvnfc+rprop+,rigid+rprop++fusion_off")}
    assert by["dvnfc+irprop+"] == ("controller.variant=dvnfc", "controller.optimizer=irprop+")
    assert by["dvnfc+rprop+"] == ("controller.variant=dvnfc", "controller.optimizer=rprop+")
    assert by["rigid+rprop++fusion_off"] == (
        "controller.variant=rigid",
        "controller.optimizer=rprop+",
        "fusion.enabled=false",
    )
    for bad in ("dvnfc+rprop", "dvnfc+fusion_offx", "dvnfc+fusion_off+", "dvnfc++rprop-"):
        with pytest.raises(InputError, match="unknown ablation"):
            parse_variants(bad)
    # a row is what its name says: two optimizers, or one ablation twice, is no variant
    with pytest.raises(InputError, match=r"'irprop-' and 'rprop-' both set controller\.optimizer"):
        parse_variants("dvnfc+rprop-+irprop-")
    with pytest.raises(InputError, match="'fusion_off' is given twice"):
        parse_variants("dvnfc+fusion_off+fusion_off")


def test_compare_refuses_a_scenario_given_twice(tmp_path: Path) -> None:
    variants = parse_variants("dvnfc")
    path = str(resolve_scenario("blue_uniform"))
    for twice in (("blue_uniform", "blue_uniform"), ("blue_uniform", path)):
        req = CompareRequest(scenarios=twice, duration_s=1.0)
        # named as typed: "(blue_uniform and blue_uniform)", not the first one's resolved path
        with pytest.raises(
            InputError, match=re.escape(f"'blue_uniform' is given twice ({twice[0]} and {twice[1]})")
        ):
            compare_jobs(req, variants, (0,), tmp_path)


def test_compare_runs_an_ablation_ending_in_plus(tmp_path: Path) -> None:
    out = tmp_path / "c"
    code, stdout, stderr = dvnfc(
        "compare", "blue_uniform", "--variants", "dvnfc+rprop+", "--seeds", "0",
        "--duration", "1", "--workers", "1", "--out", str(out), "--json",
    )  # fmt: skip
    assert code == 0, stderr
    doc = json.loads(stdout)
    assert [r["variant"] for r in doc["rows"]] == ["dvnfc+rprop+"]
    _, rows = read_csv(out / "compare.csv")
    assert [(r["variant"], r["seed"]) for r in rows] == [("dvnfc+rprop+", "0")]


class _Crash:
    """Unpickled in a pool worker, it ends that process as a crash in native code would."""

    def __reduce__(self) -> tuple[object, tuple[int]]:
        return (os._exit, (3,))


@pytest.mark.slow  # a process pool and a re-run
def test_a_compare_worker_that_dies_is_recorded_and_the_others_go_on(tmp_path: Path) -> None:
    ok = compare_jobs(
        CompareRequest(scenarios=("blue_uniform",), duration_s=1.0), parse_variants("dvnfc"), (0,), tmp_path
    )[0]
    bomb: object = _Crash()
    crash = dataclasses.replace(ok, seed=1, run_dir=str(tmp_path / "crash"), scenario_obj=bomb)
    with _results([crash, ok], workers=2) as rows:  # multiprocessing.Pool waited forever here
        by_seed = {r.seed: r for r in rows}
    assert by_seed[1].error == CRASHED and by_seed[1].metrics is None
    assert by_seed[0].error is None and by_seed[0].metrics is not None


# -- golden --------------------------------------------------------------------------------------


def _golden_with(tmp_path: Path, provenance: dict[str, object]) -> Path:
    gdir = tmp_path / "golden" / "blue_uniform"
    gdir.mkdir(parents=True)
    base = {"camera": "geometric", "seed": 0, "duration_s": 3.0, "overrides": []}
    (gdir / "provenance.json").write_text(json.dumps({**base, **provenance}))
    return gdir


@pytest.mark.parametrize(
    ("provenance", "needle"),
    [
        ({"seed": "x"}, "seed: expected a non-negative integer"),
        ({"seed": 1.5}, "seed: expected a non-negative integer"),
        ({"duration_s": "x"}, "duration_s: expected a positive number"),
        ({"overrides": "abc"}, "overrides: expected a list"),
        ({"overrides": [1]}, "overrides: expected a list"),
    ],
)
def test_a_malformed_provenance_is_bad_input_naming_the_field(
    tmp_path: Path, provenance: dict[str, object], needle: str
) -> None:
    gdir = _golden_with(tmp_path, provenance)
    with pytest.raises(InputError, match=needle) as err:
        settings_for("blue_uniform", gdir)
    assert "provenance.json" in str(err.value)


def test_golden_update_validates_every_scenario_before_the_first_run(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    with pytest.raises(ScenarioError, match="uavs\\[3\\]"):
        update_goldens(
            ["team_of_four", "team_of_two"],
            golden_root=tmp_path / "golden",
            out_root=out,
            camera="geometric",
            duration_s=1.0,
            overrides=["uavs[3].yaw_deg=10"],  # valid for the team of four only
        )
    assert not out.exists() and not (tmp_path / "golden").exists()
    afile = tmp_path / "afile"
    afile.write_text("")
    with pytest.raises(InputError, match="not a directory \\(--golden-dir\\)"):
        update_goldens(["blue_uniform"], golden_root=afile, out_root=out, camera="geometric", duration_s=1.0)
    assert not out.exists()


def test_golden_check_cli_on_a_broken_provenance_is_one_line(tmp_path: Path) -> None:
    gdir = tmp_path / "golden" / "blue_uniform"
    shutil.copytree(Path(__file__).resolve().parents[1] / "golden" / "blue_uniform", gdir)
    prov = json.loads((gdir / "provenance.json").read_text())
    (gdir / "provenance.json").write_text(json.dumps({**prov, "seed": None, "duration_s": "soon"}))
    code, stdout, stderr = dvnfc(
        "golden", "check", "blue_uniform",
        "--golden-dir", str(tmp_path / "golden"), "--out", str(tmp_path / "o"),
    )  # fmt: skip
    assert code == 2 and stdout == ""
    assert stderr.strip().count("\n") == 0 and "provenance.json: duration_s" in stderr
    assert not (tmp_path / "o").exists()
