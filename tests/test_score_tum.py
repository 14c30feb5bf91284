"""`dvnfc score EST.tum --against REF.tum`: evo_ape's statistics, and one-line exit-2 errors on bad files.

The reference implementation is evo (GPL-3.0, test-only): the same TUM files go through evo's own
reader, association and APE; `dvnfc score --json` must agree to 1e-6 m, with and without
Umeyama alignment and with a time offset.
"""

from __future__ import annotations

import copy
import json
import logging
from pathlib import Path

import numpy as np
import pytest
from cli_run import dvnfc

from dvnfc_cli.io.tum import write_tum
from dvnfc_cli.score.ape import ape_tum

T0_S = 1_700_000_000.0
TOL_M = 1e-6


def _score(*args: str) -> tuple[int, str, str]:
    return dvnfc("score", *args)


def _path(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    tau = t - T0_S
    p = np.column_stack([0.3 * tau + np.sin(0.2 * tau), 2.0 * np.cos(0.15 * tau), 0.5 * np.sin(0.4 * tau)])
    yaw = 0.05 * tau
    q = np.column_stack([np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2), np.cos(yaw / 2)])
    return p, q


@pytest.fixture(scope="module")
def tum_pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A reference at 20 Hz and an estimate with jittered stamps, a 0.5 s offset, missing poses,
    noise, and a rigid transform (so the alignment matters)."""
    d = tmp_path_factory.mktemp("tum")
    rng = np.random.default_rng(7)
    t_ref = T0_S + np.arange(800) * 0.05
    p_ref, q_ref = _path(t_ref)
    keep = np.sort(rng.choice(t_ref.size, 600, replace=False))
    t_true = t_ref[keep] + rng.uniform(-0.012, 0.012, keep.size)  # some pairs beyond 0.01 s
    p_est, q_est = _path(t_true)
    c, s = np.cos(0.3), np.sin(0.3)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p_est = p_est @ R.T + np.array([1.0, -2.0, 0.5]) + rng.normal(0.0, 0.02, p_est.shape)
    write_tum(d / "ref.tum", t_ref, p_ref, q_ref)
    write_tum(d / "est.tum", t_true + 0.5, p_est, q_est)
    return d / "ref.tum", d / "est.tum"


@pytest.mark.parametrize("align", ["none", "se3", "sim3"])
def test_score_tum_equals_ape_and_evo(tum_pair: tuple[Path, Path], align: str) -> None:
    ref, est = tum_pair
    code, out, err = _score(str(est), "--against", str(ref), "--align", align, "--t-offset", "-0.5", "--json")
    assert code == 0, err
    doc = json.loads(out)
    assert doc["pass"] is True and doc["failures"] == [] and doc["metrics"] == {}
    ours = ape_tum(ref, est, align=align, offset_s=-0.5)
    assert doc["ape"] == pytest.approx(ours.to_json(), abs=0.0, rel=0.0)
    assert 100 < doc["ape"]["n_matched"] < 600  # jitter beyond t_max_diff drops some pairs

    pytest.importorskip("evo")
    from evo import main_ape
    from evo.core import sync
    from evo.core.metrics import PoseRelation
    from evo.tools import file_interface

    logging.getLogger("evo").setLevel(logging.ERROR)
    tr = file_interface.read_tum_trajectory_file(str(ref))
    te = file_interface.read_tum_trajectory_file(str(est))
    tr, te = sync.associate_trajectories(tr, te, max_diff=0.01, offset_2=-0.5)
    res = main_ape.ape(
        copy.deepcopy(tr),
        copy.deepcopy(te),
        pose_relation=PoseRelation.translation_part,
        align=align != "none",
        correct_scale=align == "sim3",
    )
    assert doc["ape"]["n_matched"] == te.num_poses
    for key in ("rmse", "mean", "median", "std", "min", "max", "sse"):
        assert doc["ape"][key] == pytest.approx(res.stats[key], abs=TOL_M), key
    if align == "none":  # the rigid transform is not undone: a large error
        assert doc["ape"]["rmse"] > 1.0
    else:
        assert doc["ape"]["rmse"] < 0.05


def test_score_tum_text_output_and_plot(tum_pair: tuple[Path, Path], tmp_path: Path) -> None:
    ref, est = tum_pair
    png = tmp_path / "cmp.png"
    code, out, err = _score(
        str(est), "--against", str(ref), "--align", "se3", "--t-offset", "-0.5", "--plot", str(png)
    )
    assert code == 0, err
    assert "APE (translation, m)" in out and "align se3" in out and out.rstrip().endswith("PASS")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("align", ["none", "sim3"])
def test_the_plots_difference_panel_shows_the_printed_ape(
    tum_pair: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, align: str
) -> None:
    """The figure's legend said RMSE 0.0866 where score printed 0.0863: it interpolated the
    reference at every estimate stamp instead of using the APE's matched pairs."""
    from dvnfc_cli.commands.score import ScoreRequest, score_run
    from dvnfc_cli.score import plots

    seen: dict[str, np.ndarray] = {}
    real = plots.plot_trajectory_comparison

    def spy(*args: object, **kw: object) -> Path:
        t_err, err = kw["errors"]  # type: ignore[misc]
        seen["t"], seen["err"] = np.asarray(t_err), np.asarray(err)
        return real(*args, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(plots, "plot_trajectory_comparison", spy)
    ref, est = tum_pair
    res = score_run(ScoreRequest(run=est, against=ref, align=align, offset_s=-0.5, plot=tmp_path / "p.png"))
    err = seen["err"]
    assert err.size == res["ape"]["n_matched"] and seen["t"].size == err.size
    assert float(np.sqrt(np.mean(err**2))) == pytest.approx(res["ape"]["rmse"], rel=1e-12)
    assert float(err.max()) == pytest.approx(res["ape"]["max"], rel=1e-12)


# --------------------------------------------------------------------------- bad input

_GOOD = [
    "# t x y z qx qy qz qw",
    "100.0 0 0 0 0 0 0 1",
    "100.1 1 0 0 0 0 0 1",
    "100.2 2 0 0 0 0 0 1",
    "100.3 3 1 0 0 0 0 1",
]


def _bad(lines: list[str], line_no: int, text: str) -> tuple[list[str], int]:
    out = list(lines)
    out[line_no - 1] = text
    return out, line_no


BAD_CASES = {
    "nan": (_bad(_GOOD, 3, "100.1 nan 0 0 0 0 0 1"), "not finite"),
    "unsorted": (_bad(_GOOD, 4, "100.05 2 0 0 0 0 0 1"), "before the previous one"),
    "duplicate": (_bad(_GOOD, 4, "100.1 2 0 0 0 0 0 1"), "duplicate stamp"),
    "columns": (_bad(_GOOD, 3, "100.1 1 0 0 0 0 1"), "expected 8 columns"),
    "nanoseconds": (_bad(_GOOD, 2, "100000000000000 0 0 0 0 0 0 1"), "nanoseconds"),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
@pytest.mark.parametrize("role", ["estimate", "reference"])
def test_bad_tum_is_one_line_exit_2_naming_file_and_line(case: str, role: str, tmp_path: Path) -> None:
    (lines, line_no), reason = BAD_CASES[case]
    bad = tmp_path / f"{case}.tum"
    bad.write_text("\n".join(lines) + "\n")
    good = tmp_path / "good.tum"
    good.write_text("\n".join(_GOOD) + "\n")
    est, ref = (bad, good) if role == "estimate" else (good, bad)
    code, out, err = _score(str(est), "--against", str(ref))
    assert code == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert f"{bad}:{line_no}:" in err and reason in err
    assert "Traceback" not in err


def test_no_overlap_in_time_is_exit_2_naming_both_files(tmp_path: Path) -> None:
    ref = tmp_path / "ref.tum"
    est = tmp_path / "est.tum"
    ref.write_text("\n".join(_GOOD) + "\n")
    est.write_text("\n".join(ln.replace("100.", "200.") for ln in _GOOD) + "\n")
    code, _, err = _score(str(est), "--against", str(ref))
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert "no overlap in time" in err and str(ref) in err and str(est) in err


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--golden", "golden"], "--golden needs a run"),
        (["--report", "r.html", "--against", "X"], "--report needs a run"),
        ([], "add --against"),
    ],
)
def test_tum_run_only_takes_against(args: list[str], needle: str, tmp_path: Path) -> None:
    est = tmp_path / "est.tum"
    est.write_text("\n".join(_GOOD) + "\n")
    code, _, err = _score(str(est), *args)
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1


def test_missing_run_is_exit_2(tmp_path: Path) -> None:
    code, _, err = _score(str(tmp_path / "nope"))
    assert code == 2 and "no such file or directory" in err
    empty = tmp_path / "empty_dir"
    empty.mkdir()
    code, _, err = _score(str(empty))
    assert code == 2 and "not a run directory" in err
