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
