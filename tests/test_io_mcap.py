"""The run log writer: read back by rosbags AND by mcap + mcap_ros2, interruption, determinism."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from dvnfc_cli import records
from dvnfc_cli.errors import BagError, InputError
from dvnfc_cli.io import rosmsg as rm
from dvnfc_cli.io.mcap_log import (
    McapLogWriter,
    ScanStatus,
    iter_records_tolerant,
    offered_qos,
    read_attachment,
    read_metadata,
    salvage_mcap,
)

META = {"dvnfc": {"version": "0.1.0", "seed": "3"}, "scenario": {"yaml": "name: demo\nduration_s: 1.0\n"}}
ATTACH = b"name: demo\nduration_s: 1.0\n"


def _messages(n_steps: int = 4) -> list[tuple[str, int, object]]:
    """Every SPEC topic type of one UAV plus the worker's ground truth and dvnfc's JSON streams."""
    rng = np.random.default_rng(5)
    t = rm.UavTopics("uav1")
    intr = records.Intrinsics.from_vfov(16, 12, 60.0)
    out: list[tuple[str, int, object]] = []
    for k in range(n_steps):
        t_ns = 1_000_000_000 + k * 33_333_333
        q = np.array([0.0, 0.0, np.sin(0.1 * k), np.cos(0.1 * k)])
        odom = records.Odometry(t_ns, rng.normal(size=3), q, rng.normal(size=3), np.eye(3) * 0.01)
        est = records.Estimate(t_ns, "uav1", rng.normal(size=6), np.eye(6) * (k + 1))
        det = records.Detection(t_ns, "uav1", None, rng.normal(size=3), np.eye(3) * 0.2)
        pair = rm.detection_msgs(det)
        assert pair is not None
        rgb = rng.integers(0, 256, (12, 16, 3), dtype=np.uint8)
        depth = rng.uniform(0.5, 20.0, (12, 16)).astype(np.float32)
        tm = records.TeammateMessage(
            t_ns, records.Estimate(t_ns - 5, "uav2", np.zeros(6), np.eye(6)), np.ones(3)
        )
        out += [
            (t.camera_info, t_ns, rm.camera_info_msg(t_ns, intr, frame_id=t.camera_frame)),
            (t.image_raw, t_ns, rm.image_msg(t_ns, rgb, "rgb8", frame_id=t.camera_frame)),
            (
                t.image_compressed,
                t_ns,
                rm.compressed_image_msg(t_ns, rgb, frame_id=t.camera_frame, fmt="png"),
            ),
            (t.depth, t_ns, rm.image_msg(t_ns, depth, "32FC1", frame_id=t.camera_frame)),
            ("/uav1/camera/depth_mm", t_ns, rm.image_msg(t_ns, depth, "16UC1", frame_id=t.camera_frame)),
            (t.odom, t_ns, rm.odometry_msg(odom, uav_id="uav1")),
            (t.ground_truth_pose, t_ns, rm.pose_stamped_msg(t_ns, odom.p_world_m, q)),
            (t.detection, t_ns, pair[0]),
            (t.detection_covariance, t_ns, pair[1]),
            (t.human_estimate, t_ns, rm.human_estimate_msg(est)),
            (t.human_estimate_state, t_ns, rm.human_estimate_state_msg(est)),
            (
                t.desired_pose,
                t_ns,
                rm.desired_pose_msg(records.DesiredPose(t_ns, "uav1", np.ones(3), 0.5, 1.0, 3)),
            ),
            (rm.HUMAN_GT_TOPIC, t_ns, rm.pose_stamped_msg(t_ns, np.zeros(3), [0, 0, 0, 1.0])),
            (t.received, t_ns, rm.received_msg(tm)),
            (rm.EVENTS_TOPIC, t_ns, rm.event_msg(t_ns, "comm_loss", active=k % 2 == 0)),
        ]
    return out


def _write(path: Path, msgs: list[tuple[str, int, object]], **kw: Any) -> None:
    with McapLogWriter(path, metadata=META, **kw) as w:
        for topic, t_ns, msg in msgs:
            w.write_msg(topic, t_ns, msg)
        w.add_attachment("scenario.yaml", "application/yaml", ATTACH)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_every_topic_type_reads_back_with_rosbags(tmp_path: Path, compression: str) -> None:
    msgs = _messages()
    path = tmp_path / "run.mcap"
    _write(path, msgs, compression=compression, chunk_size=4096)
    expected = [(topic, t, rm.msgtype_of(m), rm.serialize(m)) for topic, t, m in msgs]
    with AnyReader([path]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        assert types == {topic: mt for topic, _, mt, _ in expected}
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert set(counts.values()) == {4}
        got = []
        for conn, t_ns, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)  # with the typestore built from our schemas
            assert rm.serialize(msg) == bytes(raw)
            got.append((conn.topic, t_ns, conn.msgtype, bytes(raw)))
    assert sorted(got) == sorted(expected)
    # and the inverse converters work on what rosbags hands back
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == "/uav1/odom"]
        _, t_ns, raw = next(iter(reader.messages(connections=conns)))
        odom = rm.odometry_from_msg(reader.deserialize(raw, conns[0].msgtype))
        assert odom.t_ns == t_ns == msgs[5][1]


def test_every_topic_type_decodes_with_mcap_ros2(tmp_path: Path) -> None:
    msgs = _messages()
    path = tmp_path / "run.mcap"
    _write(path, msgs)
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == "ros2" and header.library.startswith("dvnfc/")
        decoded = list(reader.iter_decoded_messages(log_time_order=False))
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        atts = list(reader.iter_attachments())
    assert len(decoded) == len(msgs)
    for (schema, channel, message, obj), (topic, t_ns, src) in zip(decoded, msgs, strict=True):
        assert schema is not None
        assert channel.topic == topic and message.log_time == t_ns == message.publish_time
        assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
        assert schema.name == rm.msgtype_of(src)
        if hasattr(src, "header"):
            assert obj.header.stamp.sec * 10**9 + obj.header.stamp.nanosec == t_ns
            assert obj.header.frame_id == src.header.frame_id
    by_topic = {c.topic: o for _, c, _, o in decoded}  # the last of each
    last = {topic: m for topic, _, m in msgs}
    odom = last["/uav1/odom"]
    assert by_topic["/uav1/odom"].pose.pose.position.x == odom.pose.pose.position.x  # type: ignore[attr-defined]
    assert bytes(by_topic["/uav1/camera/image_raw"].data) == bytes(last["/uav1/camera/image_raw"].data)  # type: ignore[attr-defined]
    assert list(by_topic["/uav1/camera/camera_info"].k) == list(last["/uav1/camera/camera_info"].k)  # type: ignore[attr-defined]
    assert list(by_topic["/uav1/human_estimate/state"].data) == list(last["/uav1/human_estimate/state"].data)  # type: ignore[attr-defined]
    assert by_topic["/dvnfc/events"].data == last["/dvnfc/events"].data  # type: ignore[attr-defined]
    assert meta == META
    assert [(a.name, a.media_type, a.data, a.log_time, a.create_time) for a in atts] == [
        ("scenario.yaml", "application/yaml", ATTACH, 0, 0)
    ]


def test_two_identical_writes_are_byte_identical(tmp_path: Path) -> None:
    msgs = _messages()
    _write(tmp_path / "a.mcap", msgs, chunk_size=2048)
    _write(tmp_path / "b.mcap", _messages(), chunk_size=2048)
    assert (tmp_path / "a.mcap").read_bytes() == (tmp_path / "b.mcap").read_bytes()


def test_interrupted_run_closed_by_the_with_block_is_a_complete_log(tmp_path: Path) -> None:
    msgs = _messages()
    path = tmp_path / "run.mcap"
    with pytest.raises(KeyboardInterrupt), McapLogWriter(path, metadata=META, chunk_size=1024) as w:
        for i, (topic, t_ns, msg) in enumerate(msgs):
            if i == 23:
                raise KeyboardInterrupt
            w.write_msg(topic, t_ns, msg)
    assert w.closed
    with AnyReader([path]) as reader:
        n = sum(1 for _ in reader.messages())
    assert n == 23
    with path.open("rb") as f:
        reader2 = make_reader(f, decoder_factories=[DecoderFactory()])
        assert sum(1 for _ in reader2.iter_decoded_messages()) == 23
        assert {m.name for m in reader2.iter_metadata()} == set(META)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.mcap"]  # nothing left behind


_KILLED_WRITER = textwrap.dedent(
    """
    import os, signal, sys
    from pathlib import Path
    from dvnfc_cli.io import rosmsg as rm
    from dvnfc_cli.io.mcap_log import McapLogWriter
    w = McapLogWriter(Path(sys.argv[1]), metadata={"dvnfc": {"seed": "1"}}, flush_interval_ns=1_000_000_000)
    for i in range(25):
        t = i * 100_000_000
        w.write_msg("/uav1/ground_truth/pose", t, rm.pose_stamped_msg(t, [i, 0.0, 0.0], [0, 0, 0, 1.0]))
    os.kill(os.getpid(), signal.SIGKILL)
    """
)


def test_hard_killed_writer_leaves_every_flushed_chunk_readable(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    proc = subprocess.run([sys.executable, "-c", _KILLED_WRITER, str(path)], check=False, timeout=60)
    assert proc.returncode == -signal.SIGKILL
    # flushes after the messages at t = 1.0 s and 2.0 s: 21 messages are on disk, 4 were lost
    status = ScanStatus()
    recs = list(iter_records_tolerant(path, status))
    assert not status.complete and status.error is not None
    assert sum(type(r).__name__ == "Message" for r in recs) == 21
    assert read_metadata(path) == {"dvnfc": {"seed": "1"}}  # no footer: found by scanning
    fixed = tmp_path / "fixed.mcap"
    report = salvage_mcap(path, fixed)
    assert report.messages == 21 and not report.complete
    with AnyReader([fixed]) as reader:
        xs = [rm.pose_from_msg(reader.deserialize(raw, c.msgtype))[1][0] for c, _, raw in reader.messages()]
    assert xs == [float(i) for i in range(21)]
    with fixed.open("rb") as f:
        assert {m.name for m in make_reader(f).iter_metadata()} == {"dvnfc"}


def test_a_chunk_whose_bytes_changed_ends_the_scan_at_its_crc(tmp_path: Path) -> None:
    """Uncompressed chunks decode whatever their bytes are: only the chunk CRC tells a flipped
    byte. The scan of a log without its footer (the path damage takes) stops there, keeping the
    chunks before it, instead of handing on a message with changed bytes."""
    path = tmp_path / "run.mcap"
    _write(path, _messages(6), compression="none", chunk_size=2048)
    data = bytearray(path.read_bytes())
    with path.open("rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes  # type: ignore[union-attr]
    assert len(chunks) >= 3
    second = chunks[1]
    cut = chunks[-1].chunk_start_offset  # drop the last chunk and the footer: no index to seek by
    inside = second.chunk_start_offset + second.chunk_length - 40  # within its last message
    data[inside] ^= 0xFF
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data[:cut]))
    status = ScanStatus()
    recs = list(iter_records_tolerant(damaged, status))
    assert not status.complete and status.reason is not None and "crc validation failed" in status.reason
    kept = [bytes(r.data) for r in recs if isinstance(r, Message)]
    with path.open("rb") as f:
        (first, *_rest) = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    in_first = [bytes(r.data) for r in breakup_chunk(first) if isinstance(r, Message)]
    assert kept == in_first and kept  # the first chunk whole, nothing of the second


def test_salvage_of_a_complete_log_keeps_everything(tmp_path: Path) -> None:
    msgs = _messages(2)
    _write(tmp_path / "a.mcap", msgs)
    report = salvage_mcap(tmp_path / "a.mcap", tmp_path / "b.mcap")
    assert report.complete and report.messages == len(msgs) and report.error is None
    assert read_metadata(tmp_path / "b.mcap") == META
    assert read_attachment(tmp_path / "b.mcap", "scenario.yaml") == ATTACH
    assert read_attachment(tmp_path / "b.mcap", "other.yaml") is None
    with (tmp_path / "b.mcap").open("rb") as f:
        r = make_reader(f)
        assert [a.name for a in r.iter_attachments()] == ["scenario.yaml"]
        assert sum(1 for _ in r.iter_messages()) == len(msgs)


def test_not_an_mcap_is_a_bag_error(tmp_path: Path) -> None:
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello world, not mcap")
    with pytest.raises(BagError, match="not an MCAP file"):
        list(iter_records_tolerant(bad))


@pytest.mark.parametrize("size", [8, 13, 30])
def test_an_mcap_cut_inside_its_first_record_says_so(tmp_path: Path, size: int) -> None:
    """The magic and part of the header record: an MCAP file cut short, not "not an MCAP file",
    and a fixed-size field cut off reads as the end of the file (not struct's wording)."""
    w = McapLogWriter(tmp_path / "a.mcap")
    w.write_msg("/a", 0, rm.point_stamped_msg(0, [0, 0, 0]))
    w.close()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes((tmp_path / "a.mcap").read_bytes()[:size])
    with pytest.raises(BagError) as info:
        list(iter_records_tolerant(cut))
    assert str(info.value) == (
        f"{cut}: an MCAP file truncated or damaged before the end of its first record "
        f"(unexpected end of file; {size} bytes)"
    )


def test_a_field_that_does_not_unpack_is_the_end_only_at_the_end() -> None:
    from struct import error

    from dvnfc_cli.io.mcap_log import _describe

    err = error("unpack requires a buffer of 8 bytes")
    assert _describe(err, at_end=True) == "unexpected end of file"
    assert _describe(err, at_end=False) == (
        "a record shorter than its fields (unpack requires a buffer of 8 bytes)"
    )


def test_topic_type_conflict_and_use_after_close(tmp_path: Path) -> None:
    w = McapLogWriter(tmp_path / "run.mcap")
    w.write_msg("/a", 0, rm.pose_stamped_msg(0, [0, 0, 0], [0, 0, 0, 1.0]))
    with pytest.raises(ValueError, match="already carries geometry_msgs/msg/PoseStamped"):
        w.write_msg("/a", 1, rm.point_stamped_msg(1, [0, 0, 0]))
    w.close()
    w.close()  # idempotent
    with pytest.raises(ValueError, match="closed"):
        w.write_msg("/a", 2, rm.pose_stamped_msg(2, [0, 0, 0], [0, 0, 0, 1.0]))


def test_unwritable_path_is_an_input_error(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="cannot write the log"):
        McapLogWriter(tmp_path / "missing_dir" / "run.mcap")


def test_metadata_values_must_be_strings(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with pytest.raises(TypeError, match="must be str"):
        McapLogWriter(path, metadata={"dvnfc": {"seed": 3}})  # type: ignore[dict-item]
    with path.open("rb") as f:  # the writer closed what it had started
        assert sum(1 for _ in make_reader(f).iter_messages()) == 0
    assert os.path.getsize(path) > 0


# -- the lean chunk writer against mcap's own Writer


def _reference_log(path: Path, ops: list[tuple[Any, ...]], *, chunk_size: int, compression: str) -> None:
    """The calls of `ops` through mcap's Writer, as McapLogWriter made them before it packed its
    own message records: registration on first use, a flush every second of log time."""
    from mcap.writer import CompressionType, Writer

    from dvnfc_cli.io.mcap_log import LIBRARY

    kinds = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
    with path.open("wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=kinds[compression])
        w.start(profile="ros2", library=LIBRARY)
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        seq: dict[int, int] = {}
        last: int | None = None

        def channel(topic: str, msgtype: str) -> int:
            if topic not in channels:
                if msgtype not in schemas:
                    text = rm.msgdef(msgtype).encode()
                    schemas[msgtype] = w.register_schema(name=msgtype, encoding="ros2msg", data=text)
                channels[topic] = w.register_channel(
                    topic=topic,
                    message_encoding="cdr",
                    schema_id=schemas[msgtype],
                    metadata={"offered_qos_profiles": offered_qos(topic)},
                )
                seq[channels[topic]] = 0
            return channels[topic]

        for op in ops:
            if op[0] == "declare":
                channel(op[1], op[2])
            elif op[0] == "write":
                _, topic, msgtype, t, data = op
                cid = channel(topic, msgtype)
                w.add_message(channel_id=cid, log_time=t, data=data, publish_time=t, sequence=seq[cid])
                seq[cid] += 1
                if last is None:
                    last = t
                elif t - last >= 1_000_000_000:
                    w.flush()  # type: ignore[no-untyped-call]
                    last = t
            elif op[0] == "metadata":
                w.add_metadata(op[1], op[2])
            elif op[0] == "attachment":
                w.add_attachment(
                    create_time=0, log_time=op[3], name=op[1], media_type="text/plain", data=op[2]
                )
            elif op[0] == "flush":
                w.flush()  # type: ignore[no-untyped-call]
        w.finish()  # type: ignore[no-untyped-call]


def _lean_log(path: Path, ops: list[tuple[Any, ...]], *, chunk_size: int, compression: str) -> None:
    with McapLogWriter(path, chunk_size=chunk_size, compression=compression) as w:
        for op in ops:
            if op[0] == "declare":
                w.declare(op[1], op[2])
            elif op[0] == "write":
                w.write(op[1], op[2], op[3], op[4])
            elif op[0] == "metadata":
                w.add_metadata(op[1], op[2])
            elif op[0] == "attachment":
                w.add_attachment(op[1], "text/plain", op[2], log_time_ns=op[3])
            elif op[0] == "flush":
                w.flush()


def _ops(n: int) -> list[tuple[Any, ...]]:
    """Declared topics (one never written), messages of every size out of log-time order at
    times, metadata and an attachment between messages, an explicit flush."""
    rng = np.random.default_rng(11)
    ops: list[tuple[Any, ...]] = [
        ("metadata", "dvnfc", {"version": "x"}),
        ("declare", "/a", rm.POSE_STAMPED),
        ("declare", "/never", rm.STRING),
    ]
    topics = [("/a", rm.POSE_STAMPED), ("/b", rm.STRING), ("/c", rm.FLOAT64_MULTI_ARRAY), ("/d", rm.STRING)]
    t = 0
    for k in range(n):
        t += int(rng.integers(0, 150_000_000))
        topic, msgtype = topics[int(rng.integers(0, len(topics)))]
        jitter = int(rng.integers(0, 3)) * 1_000
        ops.append(("write", topic, msgtype, max(0, t - jitter), rng.bytes(int(rng.integers(0, 900)))))
        if k == n // 3:
            ops.append(("metadata", "camera_mount/uav1", {"R": "[1]"}))
        if k == n // 2:
            ops.append(("attachment", "notes.txt", b"hello", t))
        if k == 2 * n // 3:
            ops.append(("flush",))
    return ops


@pytest.mark.parametrize(
    ("n", "chunk_size", "compression"),
    [
        (0, 1024, "zstd"),
        (1, 1024, "zstd"),
        (400, 1024 * 1024, "zstd"),
        (400, 700, "lz4"),
        (400, 2048, "none"),
    ],
)
def test_lean_writer_writes_the_bytes_mcaps_writer_writes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, n: int, chunk_size: int, compression: str
) -> None:
    import types

    import mcap.writer
    import zstandard

    from dvnfc_cli.io.mcap_log import ZSTD_LEVEL

    def compress(data: bytes) -> bytes:  # mcap's Writer at dvnfc's zstd level
        return zstandard.compress(data, level=ZSTD_LEVEL)

    monkeypatch.setattr(mcap.writer, "zstandard", types.SimpleNamespace(compress=compress))
    ops = _ops(n)
    _reference_log(tmp_path / "ref.mcap", ops, chunk_size=chunk_size, compression=compression)
    _lean_log(tmp_path / "lean.mcap", ops, chunk_size=chunk_size, compression=compression)
    assert (tmp_path / "lean.mcap").read_bytes() == (tmp_path / "ref.mcap").read_bytes()
    with (tmp_path / "lean.mcap").open("rb") as f:  # and mcap checks every CRC of it
        reader = make_reader(f, validate_crcs=True)
        got = [(c.topic, m.log_time, m.data) for _, c, m in reader.iter_messages(log_time_order=False)]
    assert got == [(op[1], op[3], op[4]) for op in ops if op[0] == "write"]


def test_header_names_mcaps_library_identifier() -> None:
    from mcap.writer import LIBRARY_IDENTIFIER, MCAP0_MAGIC

    from dvnfc_cli import __version__
    from dvnfc_cli.io import mcap_log

    want = f"dvnfc/{__version__} {LIBRARY_IDENTIFIER}"
    got = mcap_log.LIBRARY
    assert got == want
    assert mcap_log.MCAP0_MAGIC == MCAP0_MAGIC


def test_channels_offer_qos_and_tf_static_is_latched(tmp_path: Path) -> None:
    """The ros2 MCAP profile requires `offered_qos_profiles` (the channels had none, so `ros2 bag
    play` published /tf_static volatile, which RViz and tf2 listeners never receive)."""
    from rosbags.interfaces import QosDurability, QosReliability

    path = tmp_path / "run.mcap"
    t0 = 1_000_000_000
    mount = rm.tf_msg(
        [("uav1/base_link", "uav1/camera_optical", t0, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))]
    )
    _write(path, [*_messages(), (rm.TF_STATIC_TOPIC, t0, mount)])
    with AnyReader([path]) as reader:
        qos = {c.topic: c.ext.offered_qos_profiles for c in reader.connections}
    assert all(len(q) == 1 and q[0].reliability is QosReliability.RELIABLE for q in qos.values())
    durability = {topic: q[0].durability for topic, q in qos.items()}
    assert durability.pop(rm.TF_STATIC_TOPIC) is QosDurability.TRANSIENT_LOCAL
    assert set(durability.values()) == {QosDurability.VOLATILE}
