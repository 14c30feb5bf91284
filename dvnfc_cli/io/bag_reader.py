"""One reader for every recorded log `dvnfc replay bag` accepts.

`open_log(path)` detects the format and returns a `LogReader` (a context manager):

- a ROS 1 `.bag` file (uncompressed, bz2 or lz4 chunks; any number of connections per topic),
- a ROS 2 bag directory (`metadata.yaml` + `.db3` or `.mcap` storage files),
- a bare `.mcap` file (ROS 2 profile, like dvnfc's own `run.mcap`), or a directory holding
  exactly one `.mcap` and no `metadata.yaml` (a dvnfc run directory).

Intact files are read through `rosbags.highlevel.AnyReader` (ROS 1 messages with the types
generated from the definitions in the bag's connection headers, on top of the ROS 1 Noetic
store; ROS 2 with the bag's own definitions on top of ROS 2 Humble). Files rosbags cannot
open are scanned record by record instead, which is how damage is survived:

- ROS 1: a bag without a usable index (interrupted recording, truncated or corrupt tail) is
  re-indexed in memory by scanning its chunks, like `rosbag reindex`, up to the first damaged
  record; the messages of an uncompressed chunk cut in the middle are kept.
- MCAP: a file without footer or summary, or with another profile, is streamed with the
  `mcap` package (`mcap_log.iter_records_tolerant`) up to the first damaged record.
- ROS 2 sqlite3: a bag whose tables rosbags refuses (a message definition of the encoding
  "unknown", as rosbag2 writes one it could not find) is read with Python's sqlite3 module.

A chunk that does not decompress (lz4, bz2 or zstd data with flipped or zeroed bytes), or an
MCAP chunk whose bytes do not match its CRC, is damage like a cut: reading stops at it, in both
readers.

`messages()` yields everything that could be read in log-time order (connections of one topic
merged), then raises `BagError("<path>: truncated/corrupt at ...")` if the file was damaged,
so a caller keeps what came before (pass `tolerate_damage=True` to only see `reader.damage`;
that also holds for damage an intact-looking file shows only when its chunks are read).
A per-message problem (bytes that do not deserialise, or a `convert` hook that fails on an
image that does not decode) is not an exception in `decoded()`: it becomes a `Warn` item (or an
`on_warning(topic, t_ns, text)` call) and is counted per topic in `reader.warning_counts`.

Times: `log_time_ns` is the time the recorder stored (ROS 1 record time, rosbag2 / MCAP log
time); `start_ns` is inclusive and `stop_ns` exclusive. Header stamps are the caller's choice
(`stamp_ns`).
"""

from __future__ import annotations

import bz2
import io
import os
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Final, NamedTuple, Protocol

import numpy as np
import yaml
from mcap.records import Channel, Message, Metadata, Schema
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader
from rosbags.rosbag1.reader import Header as Ros1Header
from rosbags.rosbag1.reader import ReaderError as Ros1ReaderError
from rosbags.rosbag1.reader import RecordType, normalize, read_uint32
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.msg import normalize_msgtype
from rosbags.typesys.store import Typestore

from dvnfc_cli.errors import BagError, DvnfcError
from dvnfc_cli.io import mcap_log, rosmsg
from dvnfc_cli.io.mcap_log import MCAP_MAGIC
from dvnfc_cli.io.yaml_text import yaml_error_text

ROS1_MAGIC: Final = b"#ROSBAG V2.0\n"
SQLITE_MAGIC: Final = b"SQLite format 3\x00"

FloatArray = NDArray[np.float64]


class LogFormat(StrEnum):
    ROS1 = "ros1"
    ROS2_SQLITE3 = "ros2-sqlite3"
    ROS2_MCAP = "ros2-mcap"
    MCAP = "mcap"
    """A bare MCAP file (no metadata.yaml)."""


@dataclass(frozen=True)
class TopicInfo:
    name: str
    """As recorded (a ROS 1 name may lack the leading slash)."""
    msgtype: str
    """ROS 2 style (`sensor_msgs/msg/Image`, also for ROS 1 bags); several joined by `|`."""
    count: int
    connections: int


@dataclass(frozen=True, slots=True)
class RawMessage:
    topic: str
    msgtype: str
    log_time_ns: int
    data: bytes
    encoding: str = "cdr"
    """`cdr` (ROS 2) or `ros1`."""


class Decoded(NamedTuple):
    topic: str
    msgtype: str
    t_ns: int
    """Log time."""
    msg: Any
    """The rosbags message, or what `convert` made of it."""


class Warn(NamedTuple):
    topic: str
    t_ns: int
    text: str


WarningCallback = Callable[[str, int, str], None]
Converter = Callable[[str, Any], Any]
"""`convert(msgtype, msg) -> value`; DvnfcError / ValueError / TypeError become warnings."""


class _Damage(Exception):
    """A backend stopped early; the text says where (without the path)."""


class _Backend(Protocol):
    format: LogFormat
    damage: str | None
    notes: list[str]

    def topics(self) -> list[TopicInfo]: ...
    def time_range(self) -> tuple[int, int] | None: ...
    def iter_raw(
        self, topics: set[str] | None, start: int | None, stop: int | None
    ) -> Iterator[RawMessage]: ...
    def deserialize(self, raw: RawMessage) -> Any: ...
    def metadata(self) -> dict[str, dict[str, str]]: ...
    def close(self) -> None: ...


def _err_text(err: BaseException) -> str:
    """The first line of an error's message, or its class name if it has none; a length or
    offset field the damage made absurd (Python's own overflow message) is said as such."""
    text = str(err)
    first = text.splitlines()[0] if text.strip() else type(err).__name__
    if isinstance(err, OverflowError | MemoryError):
        return f"a record's length or offset is out of range ({type(err).__name__}: {first})"
    return first


def _where(n: int, last: int | None, topics: set[str] | None) -> str:
    """Where a read stopped: `before the first message [of /a]`, `after N messages [of /a] (last at T ns)`."""
    of = ""
    if topics is not None:
        of = " of " + (", ".join(sorted(topics)) if len(topics) <= 3 else f"{len(topics)} topics")
    return f"before the first message{of}" if last is None else f"after {n} messages{of} (last at {last} ns)"


def _join_types(types: Iterable[str]) -> str:
    return "|".join(sorted(set(types))) or "?"


def _default_store(fmt: LogFormat) -> Typestore:
    return get_typestore(Stores.ROS1_NOETIC if fmt is LogFormat.ROS1 else Stores.ROS2_HUMBLE)


def _add_missing_defaults(store: Typestore, default: Typestore, needed: Iterable[str]) -> None:
    """Register the default store's definitions of the message types the bag did not define."""
    missing = {t for t in needed if t not in store.fielddefs and t in default.fielddefs}
    if not missing:
        return
    todo = {k: v for k, v in default.fielddefs.items() if k not in store.fielddefs}
    try:
        store.register(todo)
    except Exception:  # a conflicting dependency: those types stay undecodable (per-message warnings)
        return


def _register_definition(store: Typestore, msgtype: str, fmt: str, text: str) -> str | None:
    """Add one connection's definition to `store`; the reason if it cannot be used."""
    try:
        if fmt in ("ros2idl", "idl"):
            sep = "=" * 80 + "\n"
            if text.startswith(f"{sep}IDL: "):
                for part in text.split(sep)[1:]:
                    _, idl = part.split("\n", 1)
                    store.register(get_types_from_idl(idl))
            else:
                store.register(get_types_from_idl(text))
        else:
            store.register(get_types_from_msg(text, msgtype))
    except Exception as err:
        return f"definition of {msgtype} is unusable: {err}"
    return None


def _deserialize(store: Typestore, bad_types: dict[str, str], raw: RawMessage) -> Any:
    """A message of a scanning backend with its own store; BagError when its type has no
    usable definition (`bad_types` says why) or its encoding is neither CDR nor ROS 1."""
    if raw.msgtype not in store.fielddefs:
        raise BagError(bad_types.get(raw.msgtype, f"no definition of {raw.msgtype}"))
    if raw.encoding == "cdr":
        return store.deserialize_cdr(raw.data, raw.msgtype)
    if raw.encoding == "ros1":
        return store.deserialize_ros1(raw.data, raw.msgtype)
    raise BagError(f"message encoding {raw.encoding!r} is not supported")


# ------------------------------------------------------------------ intact files: rosbags AnyReader


class _AnyBackend:
    """rosbags AnyReader over one ROS 1 bag, one ROS 2 directory or one bare .mcap / .db3."""

    def __init__(self, path: Path, fmt: LogFormat, storage_files: Sequence[Path]) -> None:
        self.format = fmt
        self.damage: str | None = None
        self.notes: list[str] = []
        self._storage_files = list(storage_files)
        self._r = AnyReader([path], default_typestore=_default_store(fmt))
        self._r.open()
        _add_missing_defaults(
            self._r.typestore, _default_store(fmt), {c.msgtype for c in self._r.connections}
        )

    def topics(self) -> list[TopicInfo]:
        out = []
        for name, info in self._r.topics.items():
            types = [c.msgtype for c in info.connections]
            out.append(TopicInfo(name, _join_types(types), int(info.msgcount), len(info.connections)))
        return sorted(out, key=lambda t: t.name)

    def time_range(self) -> tuple[int, int] | None:
        if self._r.message_count == 0:
            return None
        return int(self._r.start_time), int(self._r.end_time) - 1

    def iter_raw(self, topics: set[str] | None, start: int | None, stop: int | None) -> Iterator[RawMessage]:
        conns = [c for c in self._r.connections if topics is None or c.topic in topics]
        if not conns:
            return
        enc = "ros1" if self.format is LogFormat.ROS1 else "cdr"
        n, last = 0, None
        it = self._r.messages(connections=conns, start=start, stop=stop)
        while True:
            try:
                conn, t, data = next(it)
            except StopIteration:
                return
            except Exception as err:  # rosbags has no common error class for damaged bytes
                raise _Damage(f"corrupt {_where(n, last, topics)}: {_err_text(err)}") from err
            n, last = n + 1, t
            yield RawMessage(conn.topic, conn.msgtype, int(t), bytes(data), enc)

    def deserialize(self, raw: RawMessage) -> Any:
        return self._r.deserialize(raw.data, raw.msgtype)

    def metadata(self) -> dict[str, dict[str, str]]:
        return _mcap_metadata(self._storage_files)

    def close(self) -> None:
        self._r.close()


def _mcap_metadata(files: Sequence[Path]) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for f in files:
        if f.suffix == ".mcap" or _magic(f, len(MCAP_MAGIC)) == MCAP_MAGIC:
            try:
                out.update(mcap_log.read_metadata(f))
            except BagError:
                continue
    return out


# ------------------------------------------------------------------ damaged ROS 1 bags: scan the records


def _decompress_ros1(compression: str, data: bytes, complete: bool) -> bytes:
    """Chunk payload; best effort on a truncated one (bz2 streams, raw bytes as they are).

    Ros1ReaderError if the bytes do not decompress (a damaged chunk): bz2 raises OSError,
    ValueError or EOFError, lz4.frame RuntimeError.
    """
    if compression == "none":
        return data
    try:
        if compression == "bz2":
            return bz2.decompress(data) if complete else bz2.BZ2Decompressor().decompress(data)
        if compression == "lz4":
            import lz4.frame  # rosbags' own dependency for ROS 1 lz4 chunks

            if complete:
                return bytes(lz4.frame.decompress(data))
            return bytes(lz4.frame.LZ4FrameDecompressor().decompress(data))
    except (OSError, ValueError, EOFError, RuntimeError) as err:
        raise Ros1ReaderError(f"the {compression} data does not decompress ({_err_text(err)})") from err
    raise Ros1ReaderError(f"chunk compression {compression!r} is not supported")


@dataclass
class _Ros1Conn:
    topic: str
    msgtype: str
    msgdef: str
    count: int = 0


@dataclass
class _Ros1Chunk:
    data_pos: int
    size: int
    compression: str
    complete: bool


class _Ros1ScanBackend:
    """A ROS 1 bag read by scanning its records (no index needed)."""

    format = LogFormat.ROS1

    def __init__(self, path: Path, reason: str | None) -> None:
        self.path = path
        self.damage: str | None = None
        self.notes: list[str] = []
        self.conns: dict[int, _Ros1Conn] = {}
        self.chunks: list[_Ros1Chunk] = []
        # (time, chunk index, offset in the chunk payload, connection id): file order kept for ties
        self.index: list[tuple[int, int, int, int]] = []
        try:
            self._f: BinaryIO = path.open("rb")
        except OSError as err:
            raise BagError(f"cannot read: {err.strerror}", path=path) from err
        try:
            self._scan(reason)
        except BaseException:
            self._f.close()
            raise
        self.index.sort(key=lambda e: e[0])
        self._store = get_typestore(Stores.EMPTY)
        self._bad_types: dict[str, str] = {}
        for conn in self.conns.values():
            if conn.msgtype in self._store.fielddefs or conn.msgtype in self._bad_types:
                continue
            why = _register_definition(self._store, conn.msgtype, "msg", conn.msgdef)
            if why is not None:
                self._bad_types[conn.msgtype] = why
        _add_missing_defaults(self._store, _default_store(LogFormat.ROS1), self._bad_types)
        self._cache: tuple[int, bytes] = (-1, b"")

    def _scan(self, reason: str | None) -> None:
        f = self._f
        size = os.fstat(f.fileno()).st_size
        if f.readline() != ROS1_MAGIC:
            raise BagError("not a ROS 1 (v2.0) bag: bad magic line", path=self.path)
        try:
            hdr = Ros1Header.read(f, RecordType.BAGHEADER)
            index_pos = hdr.get_uint64("index_pos")
            f.seek(read_uint32(f), os.SEEK_CUR)
        except Ros1ReaderError as err:
            if f.tell() >= size:  # cut off, or a length that runs past the end
                what = f"the file ends inside the bag header record ({size} bytes)"
                raise BagError(what, path=self.path) from err
            raise BagError(f"bag header is unreadable: {err}", path=self.path) from err
        n_before = 0
        while True:
            pos = f.tell()
            if pos >= size:
                if index_pos and pos < index_pos:
                    self.damage = (
                        f"truncated at byte {pos}: the file ends before its index (at byte {index_pos})"
                    )
                break
            if index_pos and pos >= index_pos:
                break  # the index section; everything before it was read
            try:
                rec = Ros1Header.read(f)
                op = rec.get_uint8("op")
                datalen = read_uint32(f)
                if op == RecordType.CHUNK:
                    compression = rec.get_string("compression")
                    data_pos = f.tell()
                    complete = data_pos + datalen <= size
                    chunk = _Ros1Chunk(data_pos, min(datalen, size - data_pos), compression, complete)
                    try:
                        payload = _decompress_ros1(compression, f.read(chunk.size), complete)
                    except Ros1ReaderError as err:
                        raise Ros1ReaderError(f"chunk {len(self.chunks) + 1}: {err}") from err
                    self.chunks.append(chunk)
                    ok = self._scan_chunk(len(self.chunks) - 1, payload)
                    if not complete or not ok:
                        n = len(self.index) - n_before
                        self.damage = (
                            f"truncated/corrupt at byte {pos}: chunk {len(self.chunks)} is incomplete "
                            f"({n} of its messages recovered)"
                        )
                        break
                    f.seek(data_pos + datalen)
                elif op == RecordType.CONNECTION:
                    self._add_conn(rec, f.read(datalen))
                elif op == RecordType.MSGDATA:  # a message outside any chunk (not written by rosbag)
                    raise Ros1ReaderError("message record outside a chunk")
                elif op in (RecordType.IDXDATA, RecordType.CHUNK_INFO):
                    f.seek(datalen, os.SEEK_CUR)
                else:
                    raise Ros1ReaderError(f"unknown record op {op}")
                if f.tell() > size:
                    raise Ros1ReaderError("record runs past the end of the file")
            except (Ros1ReaderError, OSError, ValueError, EOFError, KeyError) as err:
                self.damage = f"truncated/corrupt at byte {pos}: {err}"
                break
            n_before = len(self.index)
        if self.damage is None:
            why = reason or "rosbags could not open it"
            if index_pos == 0:
                self.notes.append(
                    f"bag is not indexed (recording interrupted?); "
                    f"read {len(self.index)} messages by scanning"
                )
            else:
                self.notes.append(f"read by scanning its records ({why})")

    def _add_conn(self, rec: Ros1Header, data: bytes) -> None:
        cid = rec.get_uint32("conn")
        if cid in self.conns:
            return
        info = Ros1Header.read(io.BytesIO(len(data).to_bytes(4, "little") + data))
        self.conns[cid] = _Ros1Conn(
            normalize(rec.get_string("topic")),
            normalize_msgtype(info.get_string("type")),
            info.get_string("message_definition") if "message_definition" in info else "",
        )

    def _scan_chunk(self, ci: int, payload: bytes) -> bool:
        """Index the messages of one chunk payload; False if it ends in a partial record."""
        bio = io.BytesIO(payload)
        n = len(payload)
        while bio.tell() < n:
            off = bio.tell()
            try:
                rec = Ros1Header.read(bio)
                op = rec.get_uint8("op")
                datalen = read_uint32(bio)
                if bio.tell() + datalen > n:
                    return False
                if op == RecordType.CONNECTION:
                    self._add_conn(rec, bio.read(datalen))
                elif op == RecordType.MSGDATA:
                    cid = rec.get_uint32("conn")
                    t = rec.get_time("time")
                    bio.seek(datalen, os.SEEK_CUR)
                    if cid not in self.conns:
                        raise Ros1ReaderError(f"message of unknown connection {cid}")
                    self.conns[cid].count += 1
                    self.index.append((t, ci, off, cid))
                else:
                    bio.seek(datalen, os.SEEK_CUR)
            except Ros1ReaderError:
                return False
        return True

    def topics(self) -> list[TopicInfo]:
        by_topic: dict[str, list[_Ros1Conn]] = {}
        for c in self.conns.values():
            by_topic.setdefault(c.topic, []).append(c)
        return [
            TopicInfo(name, _join_types(c.msgtype for c in cs), sum(c.count for c in cs), len(cs))
            for name, cs in sorted(by_topic.items())
        ]

    def time_range(self) -> tuple[int, int] | None:
        if not self.index:
            return None
        return self.index[0][0], self.index[-1][0]

    def _payload(self, ci: int) -> bytes:
        if self._cache[0] != ci:
            ch = self.chunks[ci]
            self._f.seek(ch.data_pos)
            self._cache = (ci, _decompress_ros1(ch.compression, self._f.read(ch.size), ch.complete))
        return self._cache[1]

    def iter_raw(self, topics: set[str] | None, start: int | None, stop: int | None) -> Iterator[RawMessage]:
        n, last = 0, None
        for t, ci, off, cid in self.index:
            if start is not None and t < start:
                continue
            if stop is not None and t >= stop:
                break
            conn = self.conns[cid]
            if topics is not None and conn.topic not in topics:
                continue
            try:  # the chunks were read once by _scan; this fails only if the file changed since
                bio = io.BytesIO(self._payload(ci))
                bio.seek(off)
                Ros1Header.read(bio)
                data = bio.read(read_uint32(bio))
            except (Ros1ReaderError, OSError) as err:
                raise _Damage(f"corrupt {_where(n, last, topics)}: chunk {ci + 1}: {err}") from err
            n, last = n + 1, t
            yield RawMessage(conn.topic, conn.msgtype, t, data, "ros1")

    def deserialize(self, raw: RawMessage) -> Any:
        return _deserialize(self._store, self._bad_types, raw)

    def metadata(self) -> dict[str, dict[str, str]]:
        return {}

    def close(self) -> None:
        self._f.close()


# ------------------------------------------------------------------ damaged / non-ros2 MCAP: stream it


@dataclass
class _McapChan:
    topic: str
    msgtype: str
    encoding: str
    count: int = 0


class _McapStreamBackend:
    """MCAP files streamed with the `mcap` package up to the first damaged record."""

    def __init__(self, files: Sequence[Path], fmt: LogFormat, reason: str | None) -> None:
        self.format = fmt
        self.files = list(files)
        self.damage: str | None = None
        self.notes: list[str] = []
        self.chans: dict[tuple[int, int], _McapChan] = {}
        self._meta: dict[str, dict[str, str]] = {}
        self._sorted = True
        self._t_min: int | None = None
        self._t_max: int | None = None
        self._store = get_typestore(Stores.EMPTY)
        self._bad_types: dict[str, str] = {}
        schemas: dict[tuple[int, int], Schema] = {}
        last = -(2**63)
        n = 0
        for fi, path in enumerate(self.files):
            status = mcap_log.ScanStatus()
            for rec in mcap_log.iter_records_tolerant(path, status):
                if isinstance(rec, Schema):
                    schemas[(fi, rec.id)] = rec
                elif isinstance(rec, Channel):
                    self._add_channel(fi, rec, schemas)
                elif isinstance(rec, Message):
                    ch = self.chans.get((fi, rec.channel_id))
                    if ch is None:
                        continue
                    ch.count += 1
                    n += 1
                    t = int(rec.log_time)
                    if t < last:
                        self._sorted = False
                    last = t
                    self._t_min = t if self._t_min is None else min(self._t_min, t)
                    self._t_max = t if self._t_max is None else max(self._t_max, t)
                elif isinstance(rec, Metadata):
                    self._meta[rec.name] = dict(rec.metadata)
            where = f" of {path.name}" if len(self.files) > 1 else ""
            if not status.complete and status.data_end:  # the summary section: no message lost
                self.notes.append(
                    f"the summary section{where} is damaged ({status.reason}); "
                    "every message before it was read"
                )
            elif not status.complete and self.damage is None:
                self.damage = f"truncated/corrupt after record {status.records}{where}: {status.reason}"
        _add_missing_defaults(self._store, _default_store(fmt), {c.msgtype for c in self.chans.values()})
        if self.damage is None:
            why = reason or "rosbags could not open it"
            self.notes.insert(0, f"read by streaming the MCAP records ({why})")

    def _add_channel(self, fi: int, ch: Channel, schemas: dict[tuple[int, int], Schema]) -> None:
        if (fi, ch.id) in self.chans:  # repeated in the summary section
            return
        schema = schemas.get((fi, ch.schema_id))
        msgtype = schema.name if schema is not None else "<schemaless>"
        if schema is not None and schema.encoding == "ros1msg":  # `mcap convert x.bag`: pkg/Type
            msgtype = normalize_msgtype(msgtype)
        if schema is not None and msgtype not in self._store.fielddefs and msgtype not in self._bad_types:
            enc = schema.encoding
            if enc in ("ros2msg", "ros2idl", "ros1msg"):
                why = _register_definition(
                    self._store, msgtype, enc, bytes(schema.data).decode(errors="replace")
                )
            else:
                why = f"schema encoding {enc!r} is not supported"
            if why is not None:
                self._bad_types[msgtype] = why
        self.chans[(fi, ch.id)] = _McapChan(ch.topic, msgtype, ch.message_encoding)

    def topics(self) -> list[TopicInfo]:
        by_topic: dict[str, list[_McapChan]] = {}
        for c in self.chans.values():
            by_topic.setdefault(c.topic, []).append(c)
        return [
            TopicInfo(name, _join_types(c.msgtype for c in cs), sum(c.count for c in cs), len(cs))
            for name, cs in sorted(by_topic.items())
        ]

    def time_range(self) -> tuple[int, int] | None:
        if self._t_min is None or self._t_max is None:
            return None
        return self._t_min, self._t_max

    def _stream(self, topics: set[str] | None, start: int | None, stop: int | None) -> Iterator[RawMessage]:
        for fi, path in enumerate(self.files):
            for rec in mcap_log.iter_records_tolerant(path):
                if not isinstance(rec, Message):
                    continue
                ch = self.chans.get((fi, rec.channel_id))
                t = int(rec.log_time)
                if ch is None or (topics is not None and ch.topic not in topics):
                    continue
                if (start is not None and t < start) or (stop is not None and t >= stop):
                    continue
                yield RawMessage(ch.topic, ch.msgtype, t, bytes(rec.data), ch.encoding)

    def iter_raw(self, topics: set[str] | None, start: int | None, stop: int | None) -> Iterator[RawMessage]:
        if self._sorted:
            yield from self._stream(topics, start, stop)
        else:  # rare (a writer that did not write in log-time order): sort in memory
            yield from sorted(self._stream(topics, start, stop), key=lambda m: m.log_time_ns)

    def deserialize(self, raw: RawMessage) -> Any:
        return _deserialize(self._store, self._bad_types, raw)

    def metadata(self) -> dict[str, dict[str, str]]:
        return dict(self._meta)

    def close(self) -> None:
        return None


# ------------------------------------------------------------------ sqlite3 bags rosbags refuses


class _Sqlite3Backend:
    """ROS 2 sqlite3 storage files read with Python's sqlite3 module, for a bag rosbags refuses
    to open although its tables are intact: rosbags raises KeyError on a message_definitions row
    whose encoding is not ros2msg or ros2idl (rosbag2 writes "unknown" with no text for a type
    whose definition it could not find), which made one unrelated topic lose the whole bag.
    Those types use the ROS 2 Humble definitions where there are any (others: per-message
    warnings); messages come in timestamp order across the files."""

    def __init__(self, files: Sequence[Path], reason: str) -> None:
        import sqlite3

        self.format = LogFormat.ROS2_SQLITE3
        self.damage: str | None = None
        self.notes = [f"read with Python's sqlite3 module (rosbags could not open it: {reason})"]
        self._store = get_typestore(Stores.EMPTY)
        self._bad_types: dict[str, str] = {}
        self._dbs: list[Any] = []
        self._topics: list[dict[int, tuple[str, str]]] = []
        """Per file: topic id -> (name, type)."""
        counts: Counter[tuple[str, str]] = Counter()
        self._range: tuple[int, int] | None = None
        for path in files:
            # read-only, and read on the replay's reader thread (one thread at a time)
            db = sqlite3.connect(
                f"{path.resolve().as_uri()}?mode=ro&immutable=1", uri=True, check_same_thread=False
            )
            self._dbs.append(db)
            tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
            topics = {int(i): (str(n), str(t)) for i, n, t in db.execute("SELECT id, name, type FROM topics")}
            self._topics.append(topics)
            if "message_definitions" in tables:
                for msgtype, enc, text in db.execute(
                    "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
                ):
                    if enc in ("ros2msg", "ros2idl") and text and msgtype not in self._store.fielddefs:
                        why = _register_definition(self._store, str(msgtype), str(enc), str(text))
                        if why is not None:
                            self._bad_types[str(msgtype)] = why
            for tid, n in db.execute("SELECT topic_id, COUNT(*) FROM messages GROUP BY topic_id"):
                if int(tid) in topics:
                    counts[topics[int(tid)]] += int(n)
            lo, hi = db.execute("SELECT MIN(timestamp), MAX(timestamp) FROM messages").fetchone()
            if lo is not None:
                r: tuple[int, int] | None = self._range
                self._range = (int(lo), int(hi)) if r is None else (min(r[0], int(lo)), max(r[1], int(hi)))
        self._counts = counts
        needed = {t for topics in self._topics for _n, t in topics.values()}
        _add_missing_defaults(self._store, _default_store(LogFormat.ROS2_SQLITE3), needed)

    def topics(self) -> list[TopicInfo]:
        by_topic: dict[str, set[str]] = {}
        for topics in self._topics:
            for name, msgtype in topics.values():
                by_topic.setdefault(name, set()).add(msgtype)
        return [
            TopicInfo(name, _join_types(types), sum(self._counts[(name, t)] for t in types), len(types))
            for name, types in sorted(by_topic.items())
        ]

    def time_range(self) -> tuple[int, int] | None:
        return self._range

    def _file_messages(
        self, fi: int, topics: set[str] | None, start: int | None, stop: int | None
    ) -> Iterator[RawMessage]:
        ids = {i: nt for i, nt in self._topics[fi].items() if topics is None or nt[0] in topics}
        if not ids:
            return
        lo = -(2**63) if start is None else start
        hi = 2**63 - 1 if stop is None else stop
        rows = self._dbs[fi].execute(
            "SELECT topic_id, timestamp, data FROM messages WHERE timestamp >= ? AND timestamp < ? "
            f"AND topic_id IN ({','.join('?' * len(ids))}) ORDER BY timestamp, id",
            (lo, hi, *ids),
        )
        for tid, t, data in rows:
            name, msgtype = ids[int(tid)]
            yield RawMessage(name, msgtype, int(t), bytes(data), "cdr")

    def iter_raw(self, topics: set[str] | None, start: int | None, stop: int | None) -> Iterator[RawMessage]:
        import heapq

        parts = [self._file_messages(fi, topics, start, stop) for fi in range(len(self._dbs))]
        try:
            yield from heapq.merge(*parts, key=lambda m: m.log_time_ns)
        except Exception as err:  # sqlite3.DatabaseError: a page the file's damage made unreadable
            raise _Damage(f"corrupt: {_err_text(err)}") from err

    def deserialize(self, raw: RawMessage) -> Any:
        return _deserialize(self._store, self._bad_types, raw)

    def metadata(self) -> dict[str, dict[str, str]]:
        return {}

    def close(self) -> None:
        for db in self._dbs:
            db.close()


# ------------------------------------------------------------------ the reader


class LogReader:
    """An open log (see `open_log`). Use it as a context manager."""

    def __init__(self, path: Path, backend: _Backend) -> None:
        self.path = path
        self._b = backend
        self.warning_counts: Counter[str] = Counter()
        """Per-topic number of messages turned into warnings by `decoded()`."""
        self._topics: list[TopicInfo] | None = None
        self._closed = False
        self._read_damage: str | None = None
        """Damage met while reading messages of a file that opened as intact (first one)."""

    def __enter__(self) -> LogReader:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._b.close()

    @property
    def format(self) -> LogFormat:
        return self._b.format

    @property
    def damage(self) -> str | None:
        """Where and how the file is damaged (None for an intact file, as far as it was read)."""
        return self._b.damage if self._b.damage is not None else self._read_damage

    @property
    def notes(self) -> list[str]:
        """Things worth telling the user that are not damage (e.g. read without an index)."""
        return list(self._b.notes)

    def topics(self) -> list[TopicInfo]:
        if self._topics is None:
            self._topics = self._b.topics()
        return list(self._topics)

    def topic(self, name: str) -> TopicInfo:
        """The topic called `name` (with or without its leading slash); BagError if absent."""
        have = {t.name: t for t in self.topics()}
        for cand in (name, "/" + name.lstrip("/"), name.lstrip("/")):
            if cand in have:
                return have[cand]
        raise BagError(f"no topic {name!r} (topics: {', '.join(sorted(have)) or 'none'})", path=self.path)

    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics())

    def time_range_ns(self) -> tuple[int, int] | None:
        """(first, last) log time in ns, None for an empty log."""
        return self._b.time_range()

    def metadata(self) -> dict[str, dict[str, str]]:
        """MCAP metadata records (name -> {key: value}); empty for formats without them."""
        return self._b.metadata()

    def messages(
        self,
        topics: Iterable[str] | None = None,
        *,
        start_ns: int | None = None,
        stop_ns: int | None = None,
        tolerate_damage: bool = False,
    ) -> Iterator[RawMessage]:
        """Raw messages in log-time order; BagError at the end for a damaged file (see module doc)."""
        if self._closed:
            raise ValueError(f"{self.path}: the log is closed")
        wanted = None if topics is None else {self.topic(t).name for t in topics}
        n = 0
        try:
            for raw in self._b.iter_raw(wanted, start_ns, stop_ns):
                n += 1
                yield raw
        except _Damage as err:
            if self._read_damage is None:
                self._read_damage = str(err)
            if tolerate_damage:
                return
            delivered = " (the messages before it were delivered)" if n else ""
            raise BagError(f"{err}{delivered}", path=self.path) from err
        if self._b.damage is not None and not tolerate_damage:
            raise BagError(f"{self._b.damage}; {n} messages were read before it", path=self.path)

    def deserialize(self, raw: RawMessage) -> Any:
        """The message object of `raw`; BagError if its bytes do not hold a `raw.msgtype`."""
        try:
            return self._b.deserialize(raw)
        except BagError as err:
            raise BagError(f"{raw.topic} at {raw.log_time_ns} ns: {err}", path=self.path) from err
        except Exception as err:
            raise BagError(
                f"{raw.topic} at {raw.log_time_ns} ns: cannot deserialize {raw.msgtype} "
                f"({len(raw.data)} bytes): {_err_text(err)}",
                path=self.path,
            ) from err

    def decoded(
        self,
        topics: Iterable[str] | None = None,
        *,
        start_ns: int | None = None,
        stop_ns: int | None = None,
        on_warning: WarningCallback | None = None,
        convert: Converter | None = None,
        tolerate_damage: bool = False,
    ) -> Iterator[Decoded | Warn]:
        """Deserialised messages `(topic, msgtype, t_ns, msg)` in log-time order.

        A message that does not deserialise, or that `convert(msgtype, msg)` rejects with a
        DvnfcError / ValueError / TypeError, is counted in `warning_counts[topic]` and reported
        as `on_warning(topic, t_ns, text)` if given, else yielded as a `Warn` item.
        """
        for raw in self.messages(topics, start_ns=start_ns, stop_ns=stop_ns, tolerate_damage=tolerate_damage):
            text: str | None = None
            value: Any = None
            try:
                value = self._b.deserialize(raw)
            except Exception as err:
                text = f"cannot deserialize {raw.msgtype} ({len(raw.data)} bytes): {_err_text(err)}"
            if text is None and convert is not None:
                try:
                    value = convert(raw.msgtype, value)
                except (DvnfcError, ValueError, TypeError, AttributeError) as err:
                    text = f"unusable {raw.msgtype}: {err}"
            if text is None:
                yield Decoded(raw.topic, raw.msgtype, raw.log_time_ns, value)
                continue
            self.warning_counts[raw.topic] += 1
            full = f"{raw.topic} at t={raw.log_time_ns} ns: {text}"
            if on_warning is not None:
                on_warning(raw.topic, raw.log_time_ns, full)
            else:
                yield Warn(raw.topic, raw.log_time_ns, full)


# ------------------------------------------------------------------ opening


def _magic(path: Path, n: int = 16) -> bytes:
    try:
        with path.open("rb") as f:
            return f.read(n)
    except OSError as err:
        raise BagError(f"cannot read: {err.strerror}", path=path) from err


def _ros2_dir_info(path: Path) -> tuple[LogFormat, list[Path]]:
    meta = path / "metadata.yaml"
    try:
        doc = yaml.safe_load(meta.read_text())
    except OSError as err:
        raise BagError(f"cannot read metadata.yaml: {err.strerror}", path=path) from err
    except UnicodeDecodeError as err:
        raise BagError(f"metadata.yaml is not text: {err.reason} at byte {err.start}", path=path) from err
    except yaml.YAMLError as err:
        raise BagError(yaml_error_text(err, "metadata.yaml is not valid YAML"), path=path) from err
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(
            "metadata.yaml is not rosbag2 metadata: no rosbag2_bagfile_information mapping", path=path
        )
    if "storage_identifier" not in info:
        raise BagError(
            "metadata.yaml is not rosbag2 metadata: rosbag2_bagfile_information.storage_identifier "
            "is missing",
            path=path,
        )
    storage = str(info["storage_identifier"])
    rel = info.get("relative_file_paths") or []
    if not isinstance(rel, list):
        raise BagError(
            "metadata.yaml: rosbag2_bagfile_information.relative_file_paths is not a list", path=path
        )
    _check_ros2_fields(info, path)
    files = [path / Path(str(p)).name for p in rel]
    if storage == "sqlite3":
        return LogFormat.ROS2_SQLITE3, files
    if storage == "mcap":
        return LogFormat.ROS2_MCAP, files or sorted(path.glob("*.mcap"))
    raise BagError(f"rosbag2 storage {storage!r} is not supported (sqlite3 or mcap)", path=path)


_INT = (int,)
_ROS2_TOP_FIELDS: Final = (("message_count", _INT), ("duration", (dict,)), ("starting_time", (dict,)))
_ROS2_TOPIC_FIELDS: Final = (("name", (str,)), ("type", (str,)), ("serialization_format", (str,)))


def _check_ros2_fields(info: dict[str, Any], path: Path) -> None:
    """The fields of rosbag2 metadata that rosbags reads, with the types it needs: a wrong one is
    a BagError naming it (rosbags itself fails with a TypeError or AttributeError deep inside)."""

    def bad(field: str, want: str, value: object) -> BagError:
        return BagError(
            f"metadata.yaml: rosbag2_bagfile_information.{field}: expected {want}, got {value!r}", path=path
        )

    def check(obj: dict[str, Any], where: str, fields: Sequence[tuple[str, tuple[type, ...]]]) -> None:
        for name, types in fields:
            value = obj.get(name)
            if name in obj and (not isinstance(value, types) or isinstance(value, bool)):
                want = "an integer" if types == _INT else f"a {'mapping' if dict in types else 'string'}"
                raise bad(f"{where}{name}", want, value)

    check(info, "", _ROS2_TOP_FIELDS)
    for key, sub_key in (("duration", "nanoseconds"), ("starting_time", "nanoseconds_since_epoch")):
        if isinstance(info.get(key), dict):
            check(info[key], f"{key}.", ((sub_key, _INT),))
    for key in ("files", "topics_with_message_count"):
        items = info.get(key)
        if key in info and not isinstance(items, list):
            raise bad(key, "a list", items)
        for i, item in enumerate(items or []):
            if not isinstance(item, dict):
                raise bad(f"{key}[{i}]", "a mapping", item)
            check(item, f"{key}[{i}].", (("message_count", _INT),))
            if key == "topics_with_message_count":
                meta = item.get("topic_metadata")
                if not isinstance(meta, dict):
                    raise bad(f"{key}[{i}].topic_metadata", "a mapping", meta)
                check(meta, f"{key}[{i}].topic_metadata.", _ROS2_TOPIC_FIELDS)


def detect_format(path: str | Path) -> tuple[LogFormat, Path]:
    """(format, the path to open) of a log; BagError naming it if it is none of them."""
    p = Path(path)
    if not p.exists():
        raise BagError("no such file or directory", path=p)
    if p.is_file() and p.name == "metadata.yaml":
        p = p.parent
    if p.is_dir():
        if (p / "metadata.yaml").exists():
            return _ros2_dir_info(p)[0], p
        mcaps = sorted(p.glob("*.mcap"))
        if len(mcaps) == 1:
            return LogFormat.MCAP, mcaps[0]
        raise BagError(
            "not a ROS 2 bag directory (no metadata.yaml)"
            + (f" and {len(mcaps)} .mcap files in it" if mcaps else ""),
            path=p,
        )
    head = _magic(p)
    if (p.parent / "metadata.yaml").exists() and p.suffix in (".db3", ".mcap"):
        fmt, files = _ros2_dir_info(p.parent)
        if p.name in {f.name for f in files}:
            return fmt, p.parent
    if head.startswith(ROS1_MAGIC):
        return LogFormat.ROS1, p
    if head.startswith(b"#ROSBAG V"):
        raise BagError(
            f"ROS bag version {head[7:12].decode(errors='replace').strip()} is not supported", path=p
        )
    if head.startswith(MCAP_MAGIC):
        return LogFormat.MCAP, p
    if head.startswith(SQLITE_MAGIC) and p.suffix == ".db3":
        return LogFormat.ROS2_SQLITE3, p
    if not head:
        raise BagError("empty file, not a bag", path=p)
    raise BagError("not a ROS 1 bag, ROS 2 bag directory or MCAP file", path=p)


def _sqlite3_fallback(target: Path, given: Path, err: Exception) -> _Sqlite3Backend:
    """The sqlite3 bag rosbags refused (`err`) read directly; BagError with rosbags' reason if
    its tables cannot be read either."""
    files = _ros2_dir_info(target)[1] if target.is_dir() else [target]
    try:
        return _Sqlite3Backend(files, _reason(err))
    except Exception:  # not intact tables either (corrupt, another schema): rosbags' reason
        raise BagError(f"cannot read the ROS 2 sqlite3 bag: {_reason(err)}", path=given) from err


def _reason(err: BaseException) -> str:
    return f"{type(err).__name__}: {err}".rstrip(": ")


def open_log(path: str | Path) -> LogReader:
    """Open any supported log (see the module docstring); BagError naming the path otherwise."""
    given = Path(path)
    fmt, target = detect_format(given)
    backend: _Backend
    if fmt is LogFormat.ROS1:
        try:
            if target.suffix != ".bag":
                raise ValueError("not named .bag")
            backend = _AnyBackend(target, fmt, [])
        except Exception as err:  # no usable index, damaged header or definitions: scan the records
            backend = _Ros1ScanBackend(target, _reason(err))
    elif fmt is LogFormat.ROS2_SQLITE3:
        try:
            backend = _AnyBackend(target, fmt, [])
        except Exception as err:
            backend = _sqlite3_fallback(target, given, err)
    else:
        files = _ros2_dir_info(target)[1] if target.is_dir() else [target]
        try:
            if target.is_file() and target.suffix != ".mcap":
                raise ValueError("not named .mcap")
            backend = _AnyBackend(target, fmt, files)
        except Exception as err:  # footer-less, damaged, other profile: stream it
            backend = _McapStreamBackend(files, fmt, _reason(err))
    return LogReader(given, backend)


# ------------------------------------------------------------------ small helpers for callers


def stamp_ns(msg: Any, log_time_ns: int) -> int:
    """The header stamp of `msg` in ns, or `log_time_ns` if it has no header or a zero stamp."""
    header = getattr(msg, "header", None)
    if header is None:
        return int(log_time_ns)
    t = rosmsg.t_ns_of(header)
    return t if t > 0 else int(log_time_ns)


@dataclass(frozen=True, eq=False)
class PoseSample:
    t_ns: int
    """Header stamp (log time if the header has none)."""
    p_world_m: FloatArray
    q_xyzw: FloatArray
    frame_id: str = ""
    child_frame_id: str = ""


POSE_TYPES: Final = frozenset(
    {rosmsg.ODOMETRY, rosmsg.POSE_STAMPED, rosmsg.POSE_COV_STAMPED, rosmsg.TRANSFORM_STAMPED}
)


def pose_sample_from_msg(msgtype: str, msg: Any, log_time_ns: int) -> PoseSample:
    """Odometry, PoseStamped, PoseWithCovarianceStamped or TransformStamped (the pose of its
    child frame in its header's frame; ROS 1 or 2) -> PoseSample.

    ValueError for another type or a non-finite / zero-norm pose (the quaternion is normalised).
    """
    if msgtype == rosmsg.ODOMETRY or msgtype == rosmsg.POSE_COV_STAMPED:
        position, orientation = msg.pose.pose.position, msg.pose.pose.orientation
    elif msgtype == rosmsg.POSE_STAMPED:
        position, orientation = msg.pose.position, msg.pose.orientation
    elif msgtype == rosmsg.TRANSFORM_STAMPED:
        position, orientation = msg.transform.translation, msg.transform.rotation
    else:
        raise ValueError(
            f"{msgtype} is not a pose message "
            "(Odometry, PoseStamped, PoseWithCovarianceStamped, TransformStamped)"
        )
    p = np.array([float(position.x), float(position.y), float(position.z)])
    q = np.array([float(orientation.x), float(orientation.y), float(orientation.z), float(orientation.w)])
    norm = float(np.linalg.norm(q))
    if not (np.all(np.isfinite(p)) and np.isfinite(norm) and norm > 1e-9):
        raise ValueError(f"pose is not finite or has a zero quaternion: p={p.tolist()} q={q.tolist()}")
    return PoseSample(
        t_ns=stamp_ns(msg, log_time_ns),
        p_world_m=p,
        q_xyzw=q / norm,
        frame_id=str(getattr(getattr(msg, "header", None), "frame_id", "")),
        child_frame_id=str(getattr(msg, "child_frame_id", "")),
    )


@dataclass
class _Collected:
    samples: list[PoseSample] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)


def read_pose_samples(
    reader: LogReader,
    topic: str,
    *,
    start_ns: int | None = None,
    stop_ns: int | None = None,
    tolerate_damage: bool = False,
) -> tuple[list[PoseSample], list[str]]:
    """Every pose of one Odometry / PoseStamped / PoseWithCovarianceStamped topic, in log order,
    with the warnings of the messages that were skipped (see `align.PoseSeries.from_samples`)."""
    info = reader.topic(topic)
    out = _Collected()
    for item in reader.decoded(
        [info.name],
        start_ns=start_ns,
        stop_ns=stop_ns,
        tolerate_damage=tolerate_damage,
        on_warning=lambda _topic, _t, text: out.warnings.append(text),
    ):
        assert isinstance(item, Decoded)
        try:
            out.samples.append(pose_sample_from_msg(item.msgtype, item.msg, item.t_ns))
        except ValueError as err:
            reader.warning_counts[item.topic] += 1
            out.warnings.append(f"{item.topic} at t={item.t_ns} ns: {err}")
    return out.samples, out.warnings


def standard_convert(msgtype: str, msg: Any) -> Any:
    """A `convert` hook for `decoded()`: images are decoded (so a broken one becomes a warning).

    Image / CompressedImage -> `(stamp_ns, array, encoding)` (images.decode_*); CameraInfo ->
    records.Intrinsics; Odometry -> records.Odometry; anything else is returned as it is.
    """
    if msgtype in (rosmsg.IMAGE, rosmsg.COMPRESSED_IMAGE):
        return rosmsg.image_from_msg(msg)
    if msgtype == rosmsg.CAMERA_INFO:
        return rosmsg.intrinsics_from_camera_info(msg)
    if msgtype == rosmsg.ODOMETRY:
        return rosmsg.odometry_from_msg(msg)
    return msg


__all__ = [
    "POSE_TYPES",
    "Converter",
    "Decoded",
    "LogFormat",
    "LogReader",
    "PoseSample",
    "RawMessage",
    "TopicInfo",
    "Warn",
    "WarningCallback",
    "detect_format",
    "open_log",
    "pose_sample_from_msg",
    "read_pose_samples",
    "stamp_ns",
    "standard_convert",
]
