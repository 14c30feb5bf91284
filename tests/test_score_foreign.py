"""`dvnfc score RUN --against REF` on a run and on its exported TUM file pair the stamps alike (as
evo does, also at exactly --t-max-diff), and a replay of another project's bag (no worker ground
truth in its log) is scored against a reference and plotted instead of refused."""

from __future__ import annotations

import json
import logging
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from cli_run import dvnfc, short_default_run
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2

from dvnfc_cli.core.metrics import associate
from dvnfc_cli.io.tum import read_tum
from dvnfc_cli.score.log_reader import estimate_track, load_run
from dvnfc_cli.score.run_data import stamp_s
from dvnfc_cli.score.run_metrics import NEEDS_WORKER_TRUTH

DATASET = Path(__file__).resolve().parents[1] / "datasets" / "tower_10s" / "run.mcap"
FOREIGN_INPUTS = ("camera/image_raw/compressed", "camera/depth", "camera/camera_info", "odom")
T_MAX_DIFF_NS = 10_000_000
"""`--t-max-diff`'s default, 0.01 s: the reference's stamps are this far after the estimate's."""
STATS = ("rmse", "mean", "median", "std", "min", "max", "sse")


def _json(*args: str, ok: tuple[int, ...] = (0, 1)) -> dict[str, Any]:
    code, out, err = dvnfc(*args, "--json")
    assert code in ok, err
    doc: dict[str, Any] = json.loads(out)
    return doc


def _stamp_text(t_ns: int) -> str:
    return f"{t_ns // 1_000_000_000}.{t_ns % 1_000_000_000:09d}"


def _ns(text: str) -> int:
    sec, _, frac = text.partition(".")
    return int(sec) * 1_000_000_000 + int(frac.ljust(9, "0")[:9])


def _reference_after(est_tum: Path, out: Path, dt_ns: int = T_MAX_DIFF_NS) -> Path:
    """A reference TUM file: the estimate's poses `dt_ns` later (exact decimal stamps), 0.1 m off
    in x, so that every pose's only candidate is exactly --t-max-diff away."""
    lines = ["# t x y z qx qy qz qw"]
    for row in est_tum.read_text().splitlines():
        if not row or row.startswith("#"):
            continue
        t, x, *rest = row.split()
        lines.append(" ".join([_stamp_text(_ns(t) + dt_ns), f"{float(x) + 0.1:.9f}", *rest]))
    out.write_text("\n".join(lines) + "\n")
    return out


def _evo_matched_stamps(ref: Path, est: Path) -> tuple[np.ndarray, np.ndarray]:
    """The stamps of the pairs evo_ape associates (evo's own TUM reader and sync)."""
    pytest.importorskip("evo")
    from evo.core import sync
    from evo.tools import file_interface

    logging.getLogger("evo").setLevel(logging.ERROR)
    traj_ref = file_interface.read_tum_trajectory_file(str(ref))
    traj_est = file_interface.read_tum_trajectory_file(str(est))
    traj_ref, traj_est = sync.associate_trajectories(traj_ref, traj_est, max_diff=T_MAX_DIFF_NS / 1e9)
    return traj_ref.timestamps, traj_est.timestamps


def _assert_pairs_as_evo(run: Path, uav: str, ref: Path) -> int:
    """The run's estimate (from its log) and its exported TUM file pair with `ref` as evo does, and
    `dvnfc score` says so on both paths; returns the number of pairs."""
    est_tum = run / "trajectories" / f"{uav}_human_est.tum"
    evo_ref_t, evo_est_t = _evo_matched_stamps(ref, est_tum)
    t_ref = read_tum(ref).t_s
    t_log, _ = estimate_track(load_run(run, require_worker_truth=False).data, uav)
    t_file = read_tum(est_tum).t_s
    for t_est in (t_log, t_file):
        i_ref, i_est = associate(t_ref, t_est)
        np.testing.assert_array_equal(t_ref[i_ref], evo_ref_t)
        np.testing.assert_array_equal(t_est[i_est], evo_est_t)
    from_log = _json("score", str(run), "--against", str(ref), "--uav", uav)["ape"]
    from_file = _json("score", str(est_tum), "--against", str(ref))["ape"]
    assert from_log["n_matched"] == from_file["n_matched"] == evo_est_t.size
    for key in STATS:  # the TUM file holds positions to 9 decimals
        assert from_log[key] == pytest.approx(from_file[key], abs=1e-8), key
    # the bound was exercised: some pairs exactly 10 ms apart (in decimal) are in, some are out
    assert 0 < evo_est_t.size < t_file.size
    return int(evo_est_t.size)


# --------------------------------------------------------------------------- a run of ours


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return short_default_run(tmp_path_factory.mktemp("sim") / "run", 4)


def test_ns_stamps_become_the_seconds_a_tum_file_reads_back() -> None:
    """11 ms is 0.011000000000000001 s as `t_ns * 1e-9`, 0.011 in a TUM file: 1e-18 s that decide
    whether a pair exactly --t-max-diff apart is in."""
    for t_ns in (11_000_000, 130_000_000, 3_990_000_000, 1_700_000_000_049_999_952):
        assert stamp_s(t_ns) == float(_stamp_text(t_ns))
    assert float("0.011") != 11_000_000 * 1e-9


def test_run_and_its_tum_file_pair_stamps_at_the_bound_as_evo(sim_run: Path, tmp_path: Path) -> None:
    est_tum = sim_run / "trajectories" / "uav1_human_est.tum"
    ref = _reference_after(est_tum, tmp_path / "ref.tum")
    _assert_pairs_as_evo(sim_run, "uav1", ref)
    # stamps read from the log are the very floats of the exported file
    t_log, _ = estimate_track(load_run(sim_run).data, "uav1")
    np.testing.assert_array_equal(t_log, read_tum(est_tum).t_s)


def test_against_a_run_pairs_its_ground_truth_as_evo(sim_run: Path, tmp_path: Path) -> None:
    """`--against RUN` takes the run's worker ground truth: from the log as from human_gt.tum. The
    estimate is 5 ms before the control ticks: two truth samples are as near, and the stamps'
    last bits decide which one evo takes."""
    gt = sim_run / "trajectories" / "human_gt.tum"
    est = _reference_after(sim_run / "trajectories" / "uav2_human_est.tum", tmp_path / "est.tum", -5_000_000)
    evo_ref_t, evo_est_t = _evo_matched_stamps(gt, est)
    t_est = read_tum(est).t_s
    for t_ref in (np.asarray(load_run(sim_run).data.human_t_s), read_tum(gt).t_s):
        i_ref, i_est = associate(t_ref, t_est)
        np.testing.assert_array_equal(t_ref[i_ref], evo_ref_t)
        np.testing.assert_array_equal(t_est[i_est], evo_est_t)
    from_run = _json("score", str(est), "--against", str(sim_run))["ape"]
    from_file = _json("score", str(est), "--against", str(gt))["ape"]
    assert from_run["n_matched"] == from_file["n_matched"] == evo_est_t.size
    for key in STATS:
        assert from_run[key] == pytest.approx(from_file[key], abs=1e-8), key


# --------------------------------------------------------------------------- another project's bag


def _write_foreign(out: Path, cut_ns: int = 2_000_000_000) -> Path:
    """The dataset's first `cut_ns` as another project would have recorded it: camera, depth,
    camera_info and odometry of three UAVs, no worker ground truth, no scenario."""
    wanted = {f"/uav{k}/{s}" for k in (1, 2, 3) for s in FOREIGN_INPUTS}
    with AnyReader([DATASET]) as r, Writer2(out, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conns = [c for c in r.connections if c.topic in wanted]
        out_conns = {c.topic: w.add_connection(c.topic, c.msgtype, typestore=r.typestore) for c in conns}
        rows = sorted((t, c.topic, raw) for c, t, raw in r.messages(connections=conns) if t < cut_ns)
        for t_ns, topic, raw in rows:
            w.write(out_conns[topic], t_ns, raw)
    return out


@pytest.fixture(scope="module")
def foreign_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("foreign")
    bag = _write_foreign(root / "bag")
    run = root / "run"
    code, _, err = dvnfc("replay", "bag", str(bag), "--out", str(run))
    assert code == 0, err
    return run


def test_foreign_replay_against_a_tum_file_is_the_ape_of_its_exported_estimate(
    foreign_run: Path, sim_run: Path, tmp_path: Path
) -> None:
    ref = _reference_after(foreign_run / "trajectories" / "uav1_human_est.tum", tmp_path / "ref.tum")
    _assert_pairs_as_evo(foreign_run, "uav1", ref)
    doc = _json("score", str(foreign_run), "--against", str(ref), ok=(0,))
    # the first UAV that has an estimate, as for a run with ground truth
    assert doc["against"]["estimate"].endswith("/uav1/human_estimate")
    # shaped like the score of a run of ours; what needs the worker's truth is null
    ours = _json("score", str(sim_run), "--against", str(sim_run / "trajectories" / "human_gt.tum"))
    assert set(doc) == set(ours) and set(doc["metrics"]) == set(ours["metrics"])
    assert set(doc["ape"]) == set(ours["ape"]) and set(doc["against"]) == set(ours["against"])
    assert all(doc["metrics"][k] is None for k in NEEDS_WORKER_TRUTH)
    assert doc["metrics"]["detections"] > 0
    summary = json.loads((foreign_run / "summary.json").read_text())["metrics"]
    for name in (*NEEDS_WORKER_TRUTH, "detections"):  # as the replay's own summary says
        assert doc["metrics"][name] == summary[name], name
    # without his truth every detection counts as one of him (docs/metrics.md)
    assert doc["metrics"]["visibility_any"] is not None
    assert all(v["human_rmse_m"] is None and v["estimates"] > 0 for v in doc["per_uav"].values())


def test_foreign_replay_plots_what_it_has_and_says_what_it_cannot(foreign_run: Path, tmp_path: Path) -> None:
    png = tmp_path / "fig.png"
    code, out, err = dvnfc("score", str(foreign_run), "--plot", str(png))
    assert code == 0, err
    assert png.read_bytes().startswith(b"\x89PNG")
    notes = [line for line in out.splitlines() if line.startswith("note: not plotted")]
    assert len(notes) == 1 and "worker ground truth" in notes[0], out
    ref = _reference_after(foreign_run / "trajectories" / "uav1_human_est.tum", tmp_path / "ref.tum")
    doc = _json("score", str(foreign_run), "--against", str(ref), "--plot", str(png), ok=(0,))
    assert Path(doc["ape_plot"]).is_file() and "worker ground truth" in doc["plot_note"]


def test_foreign_replay_is_no_reference_and_no_golden(foreign_run: Path, tmp_path: Path) -> None:
    """What needs the worker's truth still says so: the replay as --against's reference, a golden."""
    est = foreign_run / "trajectories" / "uav1_human_est.tum"
    code, _, err = dvnfc("score", str(est), "--against", str(foreign_run))
    assert code == 2 and "cannot score without the worker's truth" in err
    code, _, err = dvnfc("score", str(foreign_run), "--golden", str(tmp_path))
    assert code == 2 and "cannot score without the worker's truth" in err
