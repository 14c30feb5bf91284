"""The run log's two writers (thread, process) write the same file from the same sink calls, and
the process writer reports its failures as one-line errors instead of hanging or losing them."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest

from dvnfc_cli.errors import InputError
from dvnfc_cli.io.rosmsg import odometry_msg
from dvnfc_cli.io.run_log import McapRunSink
from dvnfc_cli.io.writer_process import LogWriterError
from dvnfc_cli.records import Estimate, Odometry, TeammateMessage
from dvnfc_cli.sim.sinks import UavTick


def _feed(sink: McapRunSink, n_ticks: int) -> None:
    rng = np.random.default_rng(3)
    for k in range(n_ticks):
        t_ns = k * 10_000_000
        for uid in ("uav1", "uav2"):
            p = rng.normal(size=3)
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            odom = Odometry(t_ns, p, q, rng.normal(size=3), np.eye(3) * 0.01)
            sink.on_uav(UavTick(t_ns, uid, odom, p + 0.01, q, True))
        sink.on_human(t_ns, rng.normal(size=3), np.array([0.0, 0.0, 0.0, 1.0]))
        if k % 3 == 0:
            est = Estimate(t_ns, "uav2", rng.normal(size=6), np.eye(6) * 0.1)
            sink.on_received("uav1", TeammateMessage(t_ns + 5, est, rng.normal(size=3), None))
        if k == 7:
            sink.on_event(t_ns, "comm_loss", {"edge": "start"})
        sink.on_status(t_ns, {"uav1": 1.25, "uav2": 2.5} if k % 10 == 0 else {}, [])


@pytest.mark.parametrize("n_ticks", [1, 250])
def test_thread_and_process_writers_write_byte_identical_logs(tmp_path: Path, n_ticks: int) -> None:
    digests = {}
    for writer in ("thread", "process"):
        path = tmp_path / f"{writer}.mcap"
        sink = McapRunSink(path, uav_ids=["uav1", "uav2"], metadata={"run": {"seed": "0"}}, writer=writer)
        _feed(sink, n_ticks)
        sink.close()
        sink.close()  # idempotent
        digests[writer] = hashlib.sha256(path.read_bytes()).hexdigest()
    assert digests["thread"] == digests["process"]


def test_process_writer_ignores_a_dvnfc_cli_in_the_working_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The writer child imports the package its parent runs, not a `dvnfc_cli` that happens to
    be in the working directory (another checkout): `python -m` would put the cwd first."""
    impostor = tmp_path / "cwd" / "dvnfc_cli"
    impostor.mkdir(parents=True)
    (impostor / "__init__.py").write_text("raise ImportError('the wrong dvnfc_cli')\n")
    monkeypatch.chdir(tmp_path / "cwd")
    sink = McapRunSink(tmp_path / "run.mcap", uav_ids=["uav1", "uav2"], metadata={}, writer="process")
    _feed(sink, 20)
    sink.close()
    assert (tmp_path / "run.mcap").stat().st_size > 1000


def test_process_writer_that_cannot_open_its_file_is_an_input_error(tmp_path: Path) -> None:
    (tmp_path / "run.mcap").mkdir()  # a directory where the file should go
    sink = McapRunSink(tmp_path / "run.mcap", uav_ids=["uav1"], metadata={}, writer="process")
    with pytest.raises(InputError, match=r"run\.mcap: cannot write the log: Is a directory$"):
        sink.close()  # the parent does not wait for the child to open it: the error comes here


def test_process_writer_reports_a_failing_call_at_close(tmp_path: Path) -> None:
    sink = McapRunSink(tmp_path / "run.mcap", uav_ids=["uav1"], metadata={}, writer="process")
    sink.copy_msg(
        "/x",
        -5,
        odometry_msg(
            Odometry(0, np.zeros(3), np.array([0, 0, 0, 1.0]), np.zeros(3), np.eye(3)), uav_id="uav1"
        ),
    )
    with pytest.raises(LogWriterError, match="log time must be >= 0"):
        sink.close()
    assert (tmp_path / "run.mcap").stat().st_size > 0  # finalised with what it had


def test_unknown_writer_is_refused(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="writer must be thread or process"):
        McapRunSink(tmp_path / "run.mcap", uav_ids=["uav1"], metadata={}, writer="fibre")


def test_array_pickle_round_trips_arrays_exactly() -> None:
    """The writer pipe's compact array form: same dtype, shape and values (NaN, -0.0, inf),
    writable, C order; arrays inside records and subclasses and object arrays too."""
    import pickle

    from dvnfc_cli.io import array_pickle
    from dvnfc_cli.records import Estimate

    a = np.array([[np.nan, -0.0, np.inf], [1e-310, -1e308, 3.0]])
    objs = [
        a,
        a.T,  # not C-contiguous
        np.arange(6, dtype=np.uint16).reshape(2, 3),
        np.zeros((0, 1, 2), np.int32),
        np.float64(2.5) * np.ones(()),
        np.array([True, False]),
        np.array(["a", None], dtype=object),
        np.ma.masked_array([1.0, 2.0], mask=[False, True]),
    ]
    est = Estimate(t_ns=3, uav_id="u", x=np.arange(6.0), P=np.eye(6))
    back = pickle.loads(array_pickle.dumps((objs, est)))
    for want, got in zip(objs, back[0], strict=True):
        assert type(got) is type(want) and got.dtype == want.dtype and got.shape == want.shape
        assert got.tobytes() == want.tobytes() or (got.dtype == object and got.tolist() == want.tolist())
    assert back[0][0].flags.writeable and back[0][1].flags.c_contiguous
    assert back[0][7].mask.tolist() == [False, True]
    assert back[1].P.tolist() == est.P.tolist() and back[1].t_ns == 3


def test_packed_arrays_and_camera_ticks_keep_every_bit() -> None:
    """What the sink hands the writer: float64 arrays as bytes and shape come back bit for bit
    (NaN, -0.0, subnormals, a transposed view) and writable; a camera tick keeps what the log
    writes of it, its mount only the first time."""
    import pickle

    from dvnfc_cli.io import array_pickle, run_log
    from dvnfc_cli.records import Blob, DesiredPose, Detection, Estimate, Intrinsics, StackStep
    from dvnfc_cli.sim.sinks import CameraTick

    a = np.array([[np.nan, -0.0, np.inf], [1e-310, -1e308, 3.0]])
    for arr in (a, a.T, np.eye(6)):
        back = run_log._unpack_array(pickle.loads(array_pickle.dumps(run_log._pack_array(arr))))
        assert back.tobytes() == np.ascontiguousarray(arr).tobytes() and back.shape == arr.shape
        assert back.flags.writeable
    blob = Blob((1.5, 2.5), (1, 2, 3, 4), 12.0, np.zeros((0, 1, 2), np.int32), 4.0)
    est = Estimate(t_ns=3, uav_id="u", x=np.arange(6.0), P=np.eye(6) * 0.1)
    desired = DesiredPose(7, "u", np.ones(3), 0.5, 2.0, 9)
    step = StackStep(7, "u", Detection(7, "u", blob, None, None), est, est, desired, 1.0)
    K = Intrinsics.from_vfov(320, 240, 60.0)
    tick = CameraTick(7, "u", None, None, K, np.eye(3), np.array([0.1, 0.0, -0.05]), step, True, False)
    first = run_log.pack_camera_tick(tick, with_mount=True)
    later = run_log.pack_camera_tick(tick, with_mount=False)
    assert later.mount is None and first.mount is not None
    assert run_log._unpack_array(first.mount[1]).tolist() == [0.1, 0.0, -0.05]
    assert first.blob_seen and first.detection == (7, None, None)  # a blob, not placed
    assert first.intrinsics == (320, 240, K.fx_px, K.fy_px, K.cx_px, K.cy_px)
    assert first.fused is not None and run_log._unpack_array(first.fused[3]).tolist() == est.P.tolist()
    assert first.desired is not None and first.desired[3:] == (0.5, 2.0, 9)
    assert pickle.loads(array_pickle.dumps(first)) == first


def _payloads(path: Path, topics: set[str] | None = None) -> list[tuple[str, int, bytes]]:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        msgs = make_reader(f).iter_messages(log_time_order=False)
        out = [(c.topic, m.log_time, bytes(m.data)) for _, c, m in msgs]
    return [m for m in out if topics is None or m[0] in topics]


def test_packed_control_ticks_write_what_the_float_calls_write(tmp_path: Path) -> None:
    """on_uav / on_human send packed doubles (the encoder's `uav`, `human`): the messages, their
    order and their bits (NaN, -0.0, subnormals) are those of the float-list calls."""
    from dvnfc_cli.io.rosmsg import HUMAN_GT_TOPIC
    from dvnfc_cli.io.run_log import RunLogEncoder

    rng = np.random.default_rng(9)
    ref = RunLogEncoder(tmp_path / "ref.mcap", uav_ids=["uav1", "uav2"], metadata={}, images="none")
    sink = McapRunSink(tmp_path / "new.mcap", uav_ids=["uav1", "uav2"], metadata={}, images="none")
    for k in range(120):
        t_ns = k * 10_000_000
        for uid in ("uav1", "uav2"):
            p, q, v, pt = rng.normal(size=3), rng.normal(size=4), rng.normal(size=3), rng.normal(size=3)
            cov = rng.normal(size=(3, 3)) * 10.0 ** rng.integers(-310, 300)
            p[k % 3], cov[1, k % 3] = (np.nan, -0.0) if k % 7 == 0 else (p[k % 3], cov[1, k % 3])
            odom = Odometry(t_ns, p, q, rng.normal(size=3), cov)
            sink.on_uav(UavTick(t_ns, uid, odom, pt, q, True, v_body_mps=v))
            ref.odom(uid, t_ns, p.tolist(), q.tolist(), v.tolist(), cov.tolist())
            ref.ground_truth(uid, t_ns, pt.tolist(), q.tolist())
        h, hq = rng.normal(size=3), np.array([0.0, 0.0, -0.0, 1.0])
        sink.on_human(t_ns, h, hq)
        ref.pose(HUMAN_GT_TOPIC, t_ns, h.tolist(), hq.tolist())
        sink.on_status(t_ns, {}, [])
    sink.close()
    ref.close()
    assert _payloads(tmp_path / "new.mcap") == _payloads(tmp_path / "ref.mcap")


def test_camera_ticks_and_broadcasts_write_what_rosmsg_builds(tmp_path: Path) -> None:
    """The encoder's direct paths (camera_tick JSON, detection, estimate and desired pose from the
    packed floats, /K/received from them) give rosmsg's messages byte for byte, also where they
    fall back (numpy scalars, odd shapes, NaN cost) and for a broadcast's second receiver."""
    from dvnfc_cli.io import rosmsg as rm
    from dvnfc_cli.records import DesiredPose, Detection, Intrinsics, StackStep
    from dvnfc_cli.sim.sinks import CameraTick

    rng = np.random.default_rng(4)
    K = Intrinsics.from_vfov(320, 240, 60.0)
    tp = rm.UavTopics("uav1")
    sink = McapRunSink(tmp_path / "run.mcap", uav_ids=["uav1", "uav2"], metadata={}, images="none")
    want: list[tuple[str, int, bytes]] = []
    for k in range(8):
        t = 1_000_000_000 + k * 33_333_333
        p = rng.normal(size=3) if k % 4 != 3 else None
        cov = np.eye(3) * rng.uniform() if k % 2 == 0 else None
        det = Detection(t, "uav1", None, p, cov)
        x_shape = (6,) if k != 5 else (6, 1)  # state_and_cov takes both
        fused = Estimate(t, "uav1", rng.normal(size=x_shape), np.eye(6) * rng.uniform()) if k % 3 else None
        cost: object = [1.5, np.float64(2.5), 0.25, -0.0][k // 2 % 4]  # with a desired pose: k even
        iterations: object = [3, np.int64(4), 5, 6][k // 2 % 4]
        desired_p = rng.normal(size=3 if k != 6 else (1, 3))
        desired = DesiredPose(t, "uav1", desired_p, float(k), cost, iterations) if k % 2 == 0 else None  # type: ignore[arg-type]
        gated: object = np.bool_(True) if k == 4 else k % 2 == 1
        step = StackStep(t, "uav1", det, fused, fused, desired, None, gated)  # type: ignore[arg-type]
        tick = CameraTick(t, "uav1", None, None, K, np.eye(3), np.zeros(3), step, k % 3 == 0, False)
        sink.on_camera(tick)
        want.append((tp.camera_info, t, rm.serialize(rm.camera_info_msg(t, K, frame_id=tp.camera_frame))))
        pair = rm.detection_msgs(det)
        if pair is not None:
            want.append((tp.detection, t, rm.serialize(pair[0])))
            want.append((tp.detection_covariance, t, rm.serialize(pair[1])))
        if fused is not None:
            want.append((tp.human_estimate, t, rm.serialize(rm.human_estimate_msg(fused))))
            want.append((tp.human_estimate_state, t, rm.serialize(rm.human_estimate_state_msg(fused))))
        if desired is not None:
            want.append((tp.desired_pose, t, rm.serialize(rm.desired_pose_msg(desired))))
        tick_json = {
            "uav": "uav1",
            "detected": p is not None,
            "blob": p is not None,  # a placed detection had its blob
            "gated": gated,
            "gt_visible": k % 3 == 0,
            "dropped": False,
            "iterations": None if desired is None else iterations,
            "cost": None if desired is None else cost,
        }
        want.append(("/dvnfc/camera_tick", t, rm.serialize(rm.json_msg(tick_json))))
        est = Estimate(t - 7, "uav2", rng.normal(size=x_shape) * 1e-3, np.eye(6) * 0.5)
        sender_p = rng.normal(size=3)
        for receiver_ns in (t + 1, t + 2):  # one broadcast, two receptions: the second from the cache
            tm = TeammateMessage(receiver_ns, est, sender_p, sender_p + 1.0 if k % 2 else None)
            sink.on_received("uav1", tm)
            want.append(("/uav1/received", receiver_ns, rm.serialize(rm.received_msg(tm))))
        sink.on_status(t, {}, [])
    sink.close()
    topics = {topic for topic, _, _ in want}
    assert _payloads(tmp_path / "run.mcap", topics) == want
