"""A compressed chunk that does not decompress is damage like a truncated tail, never a traceback.

Small logs are written in tmp_path (rosbags' ROS 1 writer with lz4 / bz2 chunks, dvnfc's own
McapLogWriter with zstd / lz4 chunks) and one chunk is corrupted deterministically: the first
bytes of its compressed payload (the lz4 / zstd frame magic, bz2's `BZh` stream header) are
inverted, so the decompressor itself must reject it. The tolerant readers keep what came before
and report "does not decompress"; the CLI gives one stderr line naming the file and exit 2.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from rosbags.rosbag1 import Reader as Reader1
from rosbags.rosbag1 import Writer as Writer1
from rosbags.typesys import Stores, get_typestore
from typer.testing import CliRunner

from dvnfc_cli import records
from dvnfc_cli.cli import app
from dvnfc_cli.errors import BagError, InputError
from dvnfc_cli.io import rosmsg as rm
from dvnfc_cli.io.bag_reader import open_log
from dvnfc_cli.io.discovery import load_topic_map
from dvnfc_cli.io.mcap_log import McapLogWriter, ScanStatus, iter_records_tolerant, read_metadata

runner = CliRunner()
NOETIC = get_typestore(Stores.ROS1_NOETIC)
T0 = 1_000_000_000
DT = 50_000_000  # 20 Hz
N = 60
ODOM = "/uav1/odom"
META = {"dvnfc": {"version": "0.0-test"}}


# ------------------------------------------------------------------ writing small logs


def _noetic_odom(k: int) -> Any:
    t = T0 + k * DT
    ty = NOETIC.types
    header = ty["std_msgs/msg/Header"](
        seq=k, stamp=ty["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9), frame_id="world"
    )
    pose = ty["geometry_msgs/msg/Pose"](
        position=ty["geometry_msgs/msg/Point"](x=0.1 * k, y=0.0, z=1.0),
        orientation=ty["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )
    twist = ty["geometry_msgs/msg/Twist"](
        linear=ty["geometry_msgs/msg/Vector3"](x=2.0, y=0.0, z=0.0),
        angular=ty["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
    )
    return ty["nav_msgs/msg/Odometry"](
        header=header,
        child_frame_id="uav1/base_link",
        pose=ty["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.eye(6).ravel() * 0.01),
        twist=ty["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.eye(6).ravel() * 0.01),
    )


def write_ros1(path: Path, compression: str) -> Path:
    """N odometry messages in many small chunks."""
    writer = Writer1(path)
    writer.set_compression(getattr(Writer1.CompressionFormat, compression.upper()))
    writer.chunk_threshold = 1024
    with writer:
        conn = writer.add_connection(ODOM, "nav_msgs/msg/Odometry", typestore=NOETIC)
        for k in range(N):
            msg = _noetic_odom(k)
            writer.write(conn, T0 + k * DT, bytes(NOETIC.serialize_ros1(msg, "nav_msgs/msg/Odometry")))
    return path


def write_mcap(path: Path, compression: str) -> Path:
    with McapLogWriter(path, metadata=META, compression=compression, chunk_size=1024) as w:
        for k in range(N):
            odom = records.Odometry(
                T0 + k * DT, np.array([0.1 * k, 0.0, 1.0]), np.array([0.0, 0.0, 0.0, 1.0]),
                np.array([2.0, 0.0, 0.0]), np.eye(3) * 0.01,
            )  # fmt: skip
            w.write_msg(ODOM, T0 + k * DT, rm.odometry_msg(odom, uav_id="uav1"))
    return path


# ------------------------------------------------------------------ where the chunks are


def ros1_chunks(path: Path) -> list[tuple[int, int, int]]:
    """(payload offset, payload size, messages) of each chunk of an indexed ROS 1 bag."""
    data = path.read_bytes()
    with Reader1(path) as r:
        infos = list(r.chunk_infos)
    out = []
    for info in infos:
        header_len = int.from_bytes(data[info.pos : info.pos + 4], "little")
        size_at = info.pos + 4 + header_len
        size = int.from_bytes(data[size_at : size_at + 4], "little")
        out.append((size_at + 4, size, sum(info.connection_counts.values())))
    return out


def mcap_chunks(path: Path) -> list[tuple[int, int, int]]:
    """(payload offset, payload size, messages) of each chunk of an MCAP with a summary."""
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        times = [m.log_time for _s, _c, m in reader.iter_messages()]
    return [
        (
            ci.chunk_start_offset + ci.chunk_length - ci.compressed_size,
            ci.compressed_size,
            sum(ci.message_start_time <= t <= ci.message_end_time for t in times),
        )
        for ci in summary.chunk_indexes
    ]


def data_end(data: bytes) -> int:
    """Where the messages end: a ROS 1 bag's index_pos, an MCAP's summary start."""
    if data.startswith(b"#ROSBAG"):
        return int.from_bytes(data[data.index(b"index_pos=") + 10 :][:8], "little")
    return int.from_bytes(data[-37 + 9 : -37 + 17], "little")  # MCAP footer: summary_start


def corrupt(src: Path, dst: Path, offset: int, *, keep_index: bool = True) -> Path:
    """A copy with the first 4 bytes at `offset` inverted (a chunk's compression header)."""
    data = bytearray(src.read_bytes())
    for i in range(offset, offset + 4):
        data[i] ^= 0xFF
    if not keep_index:  # what an interrupted recording leaves: no index, no summary
        data = data[: data_end(bytes(data))]
    dst.write_bytes(bytes(data))
    return dst


def one_error_line(stderr: str, path: Path) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr and str(path) in lines[0], stderr
    return lines[0]


# ------------------------------------------------------------------ ROS 1


@pytest.mark.parametrize("compression", ["lz4", "bz2"])
def test_ros1_bad_chunk_without_index_is_damage_after_the_good_chunks(
    tmp_path: Path, compression: str
) -> None:
    """The scanning reader (no index: rosbags cannot open it) stops at the chunk that does not
    decompress, keeps the messages of the chunks before it and reports where."""
    good = write_ros1(tmp_path / "good.bag", compression)
    chunks = ros1_chunks(good)
    assert len(chunks) >= 5
    k = 3  # the fourth chunk
    bad = corrupt(good, tmp_path / "bad.bag", chunks[k][0], keep_index=False)
    before = sum(c[2] for c in chunks[:k])
    with open_log(bad) as r:
        assert r.damage is not None
        assert f"chunk {k + 1}: the {compression} data does not decompress" in r.damage
        assert r.message_count == before
        got = list(r.messages(tolerate_damage=True))
        assert len(got) == before and [m.log_time_ns for m in got] == [T0 + i * DT for i in range(before)]
    with open_log(bad) as r, pytest.raises(BagError) as info:
        for _ in r.messages():
            pass
    text = str(info.value)
    assert text.startswith(f"{bad}: truncated/corrupt at byte ") and "does not decompress" in text
    assert f"{before} messages were read before it" in text
    listing = runner.invoke(app, ["replay", "bag", str(bad), "--list"])
    assert listing.exit_code == 0, listing.output
    assert "does not decompress" in listing.stderr and "Traceback" not in listing.output


@pytest.mark.parametrize("compression", ["lz4", "bz2"])
def test_ros1_bad_first_chunk_without_index_lists_nothing_but_the_damage(
    tmp_path: Path, compression: str
) -> None:
    good = write_ros1(tmp_path / "good.bag", compression)
    bad = corrupt(good, tmp_path / "bad.bag", ros1_chunks(good)[0][0], keep_index=False)
    with open_log(bad) as r:
        assert r.message_count == 0
        assert r.damage is not None and "chunk 1: " in r.damage
    listing = runner.invoke(app, ["replay", "bag", str(bad), "--list"])
    assert listing.exit_code == 0, listing.output
    assert "does not decompress" in listing.stderr  # a warning: on stderr
    # a replay names the damage as the cause, not the missing streams it leaves
    replay = runner.invoke(app, ["replay", "bag", str(bad), "--out", str(tmp_path / "o")])
    assert replay.exit_code == 2
    line = one_error_line(replay.stderr, bad)
    assert line.startswith(f"dvnfc: error: {bad}: the log is ") and "chunk 1: " in line
    assert line.endswith("the 0 messages before the damage hold no UAV streams (images or odometry per UAV)")


@pytest.mark.parametrize("compression", ["lz4", "bz2"])
def test_ros1_bad_chunk_in_an_indexed_bag(tmp_path: Path, compression: str) -> None:
    """rosbags opens the bag from its index and meets the chunk while reading: the messages
    before it, then a BagError that says so only when some were delivered."""
    good = write_ros1(tmp_path / "good.bag", compression)
    chunks = ros1_chunks(good)
    first = corrupt(good, tmp_path / "first.bag", chunks[0][0])
    with open_log(first) as r, pytest.raises(BagError) as info:
        list(r.messages())
    text = str(info.value)
    assert text.startswith(f"{first}: corrupt before the first message: ")
    assert "delivered" not in text
    later = corrupt(good, tmp_path / "later.bag", chunks[2][0])
    before = chunks[0][2] + chunks[1][2]
    got = 0
    with open_log(later) as r, pytest.raises(BagError) as info:
        for _ in r.messages():
            got += 1
    assert got == before
    assert str(info.value).startswith(f"{later}: corrupt after {before} messages (last at ")
    assert str(info.value).endswith("(the messages before it were delivered)")
    with open_log(later) as r:  # tolerant: the prefix, and the damage is known afterwards
        assert r.damage is None
        assert len(list(r.messages(tolerate_damage=True))) == before
        assert r.damage is not None and r.damage.startswith(f"corrupt after {before} messages")


# ------------------------------------------------------------------ MCAP


def _bad_summary(src: Path, dst: Path) -> Path:
    """The topic name in the summary's channel record made invalid UTF-8 (rosbags cannot open it:
    UnicodeDecodeError), as the byte flips of a real file do."""
    data = bytearray(src.read_bytes())
    at = data.index(ODOM.encode(), data_end(bytes(data)))
    data[at + 1] = 0xFF
    dst.write_bytes(bytes(data))
    return dst


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
@pytest.mark.parametrize("tail", ["footerless", "bad_summary"])
def test_mcap_bad_chunk_when_streamed_is_damage_after_the_good_chunks(
    tmp_path: Path, compression: str, tail: str
) -> None:
    good = write_mcap(tmp_path / "good.mcap", compression)
    chunks = mcap_chunks(good)
    assert len(chunks) >= 5
    k = 3
    before = sum(c[2] for c in chunks[:k])
    bad = corrupt(good, tmp_path / "bad.mcap", chunks[k][0], keep_index=tail != "footerless")
    if tail == "bad_summary":
        bad = _bad_summary(bad, bad)
    status = ScanStatus()
    n = sum(1 for rec in iter_records_tolerant(bad, status) if type(rec).__name__ == "Message")
    assert n == before and not status.complete
    assert status.reason is not None and status.reason.startswith("a compressed chunk does not decompress")
    assert status.error is not None and status.error.startswith("damaged or truncated after ")
    assert read_metadata(bad) == META
    with open_log(bad) as r:
        assert r.damage is not None and "does not decompress" in r.damage
        assert r.damage.startswith("truncated/corrupt after record ")
        assert r.message_count == before
        assert len(list(r.messages(tolerate_damage=True))) == before
    with open_log(bad) as r, pytest.raises(BagError, match=rf"^{bad}: truncated/corrupt after record"):
        list(r.messages())
    result = runner.invoke(app, ["replay", "bag", str(bad), "--out", str(tmp_path / "rp")])
    assert result.exit_code == 2, result.output
    line = one_error_line(result.stderr, bad)
    assert "does not decompress" in line


@pytest.mark.parametrize("compression", ["zstd", "lz4"])
def test_mcap_bad_chunk_with_intact_summary(tmp_path: Path, compression: str) -> None:
    good = write_mcap(tmp_path / "good.mcap", compression)
    chunks = mcap_chunks(good)
    bad = corrupt(good, tmp_path / "bad.mcap", chunks[2][0])
    before = chunks[0][2] + chunks[1][2]
    got = 0
    with open_log(bad) as r, pytest.raises(BagError, match=rf"^{bad}: corrupt after {before} messages"):
        for _ in r.messages():
            got += 1
    assert got == before
    result = runner.invoke(app, ["replay", "bag", str(bad), "--out", str(tmp_path / "rp")])
    assert result.exit_code == 2, result.output
    one_error_line(result.stderr, bad)


@pytest.mark.slow  # a real CLI process
def test_cli_exactly_one_line_for_a_bad_lz4_bag(tmp_path: Path) -> None:
    """The reported crash (RuntimeError: LZ4F_decompress failed, exit 1), in a real process."""
    good = write_ros1(tmp_path / "good.bag", "lz4")
    bad = corrupt(good, tmp_path / "bad.bag", ros1_chunks(good)[1][0], keep_index=False)
    proc = subprocess.run(
        [sys.executable, "-m", "dvnfc_cli.cli", "replay", "bag", str(bad), "--out", str(tmp_path / "o")],
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
        env={**os.environ, "MUJOCO_GL": "egl"},
    )
    assert proc.returncode == 2, proc.stderr
    line = one_error_line(proc.stderr, bad)
    assert "chunk 2: the lz4 data does not decompress" in line


# ------------------------------------------------------------------ dvnfc score of a damaged run


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run") / "run"
    result = runner.invoke(
        app, ["simulate", "--out", str(out), "--duration", "2", "--camera", "geometric", "--images", "none"]
    )
    assert result.exit_code in (0, 1), result.output
    return out


@pytest.mark.parametrize("tail", ["intact", "bad_summary", "footerless"])
def test_score_of_a_run_with_a_bad_chunk_is_exit_2(run_dir: Path, tmp_path: Path, tail: str) -> None:
    bad_dir = tmp_path / "bad"
    shutil.copytree(run_dir, bad_dir)
    log = bad_dir / "run.mcap"
    chunks = mcap_chunks(log)
    assert len(chunks) >= 3
    corrupt(log, log, chunks[len(chunks) // 2][0], keep_index=tail != "footerless")
    if tail == "bad_summary":
        data = bytearray(log.read_bytes())
        at = data.index(b"/uav1/", data_end(bytes(data)))
        data[at + 1] = 0xFF
        log.write_bytes(bytes(data))
    result = runner.invoke(app, ["score", str(bad_dir)])
    assert result.exit_code == 2, result.output
    line = one_error_line(result.stderr, log)
    assert "corrupt" in line, line


# ------------------------------------------------------------------ ROS 2 metadata.yaml


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (
            "rosbag2_bagfile_information: [\n",
            "metadata.yaml is not valid YAML at line 2, column 1: expected the node content",
        ),
        ("- a\n- b\n", "metadata.yaml is not rosbag2 metadata: no rosbag2_bagfile_information"),
        ("rosbag2_bagfile_information: {version: 9}\n", "storage_identifier is missing"),
    ],
)
def test_malformed_metadata_yaml_is_one_readable_line(tmp_path: Path, text: str, expected: str) -> None:
    d = tmp_path / "bag"
    d.mkdir()
    (d / "metadata.yaml").write_text(text)
    result = runner.invoke(app, ["replay", "bag", str(d), "--list"])
    assert result.exit_code == 2, result.output
    line = one_error_line(result.stderr, d)
    assert expected in line
    assert "object at 0x" not in line and "Error(" not in line


_GOOD_ROS2_INFO = {
    "storage_identifier": "mcap",
    "relative_file_paths": ["b.mcap"],
    "message_count": 2,
    "duration": {"nanoseconds": 1000},
    "starting_time": {"nanoseconds_since_epoch": 5},
    "files": [{"path": "b.mcap", "message_count": 2}],
    "topics_with_message_count": [
        {"message_count": 2, "topic_metadata": {"name": "/a", "type": "std_msgs/msg/String"}}
    ],
}


@pytest.mark.parametrize(
    ("edit", "field", "expected"),
    [
        (("message_count",), "abc", "message_count: expected an integer, got 'abc'"),
        (("duration", "nanoseconds"), "1.5", "duration.nanoseconds: expected an integer, got '1.5'"),
        (("files",), "x", "files: expected a list, got 'x'"),
        (("files", 0, "message_count"), True, "files[0].message_count: expected an integer, got True"),
        (
            ("topics_with_message_count", 0, "message_count"),
            "x",
            "topics_with_message_count[0].message_count: expected an integer, got 'x'",
        ),
        (
            ("topics_with_message_count", 0, "topic_metadata", "type"),
            5,
            "topics_with_message_count[0].topic_metadata.type: expected a string, got 5",
        ),
    ],
)
def test_wrongly_typed_ros2_metadata_fields_are_named(
    tmp_path: Path, edit: tuple[str | int, ...], field: object, expected: str
) -> None:
    """rosbags reads these fields as they are and fails with a TypeError deep inside."""
    import copy

    import yaml

    info = copy.deepcopy(_GOOD_ROS2_INFO)
    node: Any = info
    for key in edit[:-1]:
        node = node[key]
    node[edit[-1]] = field
    d = tmp_path / "bag"
    d.mkdir()
    (d / "metadata.yaml").write_text(yaml.safe_dump({"rosbag2_bagfile_information": info}))
    result = runner.invoke(app, ["replay", "bag", str(d), "--list"])
    assert result.exit_code == 2, result.output
    assert one_error_line(result.stderr, d).endswith(f"metadata.yaml: rosbag2_bagfile_information.{expected}")


def test_binary_metadata_yaml_is_a_bag_error(tmp_path: Path) -> None:
    d = tmp_path / "bag"
    d.mkdir()
    (d / "metadata.yaml").write_bytes(b"\xff\xfe\x00garbage")
    with pytest.raises(BagError, match=rf"^{d}: metadata.yaml is not text"):
        open_log(d)


def test_topic_map_yaml_error_names_the_line_and_column(tmp_path: Path) -> None:
    bad = tmp_path / "map.yaml"
    bad.write_text("uavs:\n  uav1: {image: [\n")
    with pytest.raises(InputError) as info:
        load_topic_map(bad)
    text = str(info.value)
    assert text.startswith(f"{bad}: not valid YAML at line 3, column 1: ")
    assert "object at 0x" not in text and "\n" not in text
    empty = tmp_path / "empty.yaml"
    empty.write_text("")
    with pytest.raises(InputError, match="got an empty file"):
        load_topic_map(empty)
    binary = tmp_path / "bin.yaml"
    binary.write_bytes(b"\xff\xfe\x00\x01")
    with pytest.raises(InputError, match=rf"^{binary}: not a text file"):
        load_topic_map(binary)
