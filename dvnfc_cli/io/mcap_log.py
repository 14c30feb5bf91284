"""The run log writer: a ROS 2 MCAP file (profile `ros2`, schemas `ros2msg`, messages `cdr`).

`McapLogWriter` writes straight to its path (no temporary file), in zstd-compressed chunks
(lz4 or none on request). Robustness:

- Ctrl-C or any exception in the caller: leave the `with` block (or call `close()`) and the
  file is finished normally: a complete MCAP with summary and indexes, holding every message
  written so far. rosbags, mcap and Foxglove read it.
- A hard kill (SIGKILL, power loss of the process): the chunk in progress is lost but every
  chunk before it is on disk. The writer finishes a chunk whenever the log time has advanced
  `flush_interval_ns` (default 1 s of log time) past the last flush, or the chunk exceeds
  `chunk_size` bytes, and hands it to the OS. Such a file has no footer; `salvage_mcap`
  rewrites what it holds into a complete file (rosbags needs the footer, mcap's streaming
  reader does not).

Output is deterministic: the same calls give a byte-identical file (no wall-clock anywhere:
attachment times default to 0, the header names the dvnfc and mcap versions only, flushing
depends on log time and sizes only).

The file is laid out as mcap's own `Writer` lays it out (schemas and channels in the chunk that
first needs them, metadata and attachments between chunks, a message index per channel after
each chunk, a summary with schemas, channels, statistics, chunk, attachment and metadata indexes
and summary offsets, CRCs on chunks and the summary; tests check the bytes against mcap's Writer
at the same zstd level). mcap's record classes write every record but two: a message is
appended to the open chunk with a single `struct.pack` (its message index entries are plain
lists), and a message index is one `struct.pack` when its chunk is finished. A run log holds
~1,700 messages per simulated second; mcap's `Writer.add_message` (a Message dataclass, a
statistics update and one buffer write per field) cost ~4 us each, most of the log writer's time.
"""

from __future__ import annotations

import math
import os
import struct
import zlib
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from pathlib import Path
from struct import error as struct_error
from types import TracebackType
from typing import IO, TYPE_CHECKING, Final

import mcap
import zstandard  # mcap's own dependency for zstd chunks
from mcap.data_stream import RecordBuilder
from mcap.exceptions import EndOfFile, McapError, UnsupportedCompressionError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from zstandard import ZstdError

from dvnfc_cli import __version__ as DVNFC_VERSION
from dvnfc_cli.errors import BagError, InputError
from dvnfc_cli.io import rosmsg

if TYPE_CHECKING:
    from mcap.reader import McapReader

PROFILE: Final = "ros2"
SCHEMA_ENCODING: Final = "ros2msg"
MESSAGE_ENCODING: Final = "cdr"
_MCAP_VERSION = getattr(mcap, "__version__", None)
if isinstance(_MCAP_VERSION, str):
    _MCAP_LIBRARY = f"mcap-python/{_MCAP_VERSION}"
else:  # an mcap without it: mcap.writer's own identifier
    from mcap.writer import LIBRARY_IDENTIFIER as _MCAP_LIBRARY
LIBRARY: Final = f"dvnfc/{DVNFC_VERSION} {_MCAP_LIBRARY}"
"""The header's library: dvnfc's version and mcap's `LIBRARY_IDENTIFIER`, from mcap's own version
string (mcap.writer finds it in the package metadata, an import that costs the writer process
~30 ms; tests check they agree)."""
MCAP0_MAGIC: Final = b"\x89MCAP0\r\n"
DEFAULT_CHUNK_SIZE: Final = 1024 * 1024
DEFAULT_FLUSH_INTERVAL_NS: Final = 1_000_000_000

_COMPRESSION: Final = ("zstd", "lz4", "none")
ZSTD_LEVEL: Final = 1
"""zstd's fastest level (mcap's Writer uses 3): a run log's chunks compress in about half the
time to about the same size (2% larger with rendered images, 2% smaller without)."""

_MESSAGE: Final = struct.Struct("<BQHIQQ")
"""A message record's opcode, record length, channel id, sequence, log and publish time."""
_MESSAGE_FIELDS: Final = 2 + 4 + 8 + 8
"""Bytes of a message record's fields before its data."""


def _record(rec: McapRecord) -> bytes:
    """One record's bytes, as mcap's Writer writes it."""
    builder = RecordBuilder()
    rec.write(builder)
    return bytes(builder.end())  # type: ignore[no-untyped-call]


def _message_index(channel_id: int, entries: list[int]) -> bytes:
    """A MessageIndex record of (log time, offset in the chunk) pairs, flat in `entries`."""
    n = len(entries)
    return struct.pack(f"<BQHI{n}Q", Opcode.MESSAGE_INDEX, 2 + 4 + 8 * n, channel_id, 8 * n, *entries)


def _compressor(compression: str) -> tuple[str, Callable[[bytes], bytes] | None]:
    """The chunk compression's name in the file and its function (None: stored as is)."""
    if compression == "zstd":
        return "zstd", zstandard.ZstdCompressor(level=ZSTD_LEVEL).compress
    if compression == "lz4":
        try:
            import lz4.frame  # mcap's optional dependency, loaded only for lz4 chunks
        except ImportError as err:
            raise UnsupportedCompressionError("lz4") from err
        return "lz4", lz4.frame.compress
    return "", None


MCAP_MAGIC: Final = b"\x89MCAP0\r\n"
"""The 8 bytes an MCAP file starts (and ends) with."""

READ_ERRORS: Final = (McapError, ValueError, EOFError, struct_error, ZstdError, RuntimeError)
"""What the `mcap` readers raise on damaged bytes: their own errors, a record that does not parse
(struct.error, EOFError, UnicodeDecodeError -- a ValueError -- in a string, a CRC mismatch) and
a chunk that does not decompress (zstandard.ZstdError; lz4.frame raises RuntimeError)."""


def _check_str_map(name: str, data: Mapping[str, str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for key, value in data.items():
        if not isinstance(key, str) or not isinstance(value, str):
            raise TypeError(
                f"metadata {name!r}: keys and values must be str, got {key!r}: {type(value).__name__}"
            )
        out[key] = value
    return out


class _Topic:
    """A topic's channel, message type, messages so far (the next sequence number) and its
    message index entries in the open chunk ([log time, offset in the chunk, ...])."""

    __slots__ = ("count", "entries", "id", "msgtype")

    def __init__(self, channel_id: int, msgtype: str) -> None:
        self.id = channel_id
        self.msgtype = msgtype
        self.count = 0
        self.entries: list[int] = []


@cache
def offered_qos(topic: str) -> str:
    """The `offered_qos_profiles` of a channel (the ros2 MCAP profile requires it; rosbag2 writes
    YAML of one profile per publisher): reliable and keep-last, and /tf_static transient-local
    as tf2's static broadcaster offers it, so `ros2 bag play` latches the camera mounts (a
    volatile /tf_static is one that RViz and tf2 listeners never receive)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    from rosbags.rosbag2.metadata import dump_qos_v8

    latched = topic == rosmsg.TF_STATIC_TOPIC
    forever = QosTime(2147483647, 4294967295)  # rmw's "infinite" duration
    qos = Qos(
        QosHistory.KEEP_LAST,
        1 if latched else 10,
        QosReliability.RELIABLE,
        QosDurability.TRANSIENT_LOCAL if latched else QosDurability.VOLATILE,
        forever,
        forever,
        QosLiveliness.AUTOMATIC,
        forever,
        False,
    )
    return dump_qos_v8([qos])


class McapLogWriter:
    """Context manager writing a ROS 2 MCAP log.

    `metadata` records (name -> {key: value}) are written right after the header, so they
    survive an interrupted run. Topics are registered on first use with the msgtype given
    then; a later message with another msgtype on the same topic is an error. An existing
    file at `path` is replaced.
    """

    def __init__(
        self,
        path: Path,
        *,
        metadata: Mapping[str, Mapping[str, str]] | None = None,
        chunk_size: int = DEFAULT_CHUNK_SIZE,
        compression: str = "zstd",
        flush_interval_ns: int | None = DEFAULT_FLUSH_INTERVAL_NS,
    ) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of {sorted(_COMPRESSION)}, got {compression!r}")
        if chunk_size <= 0:
            raise ValueError(f"chunk_size must be positive, got {chunk_size}")
        self._compression, self._compress = _compressor(compression)
        self.path = Path(path)
        try:
            self._stream: IO[bytes] = self.path.open("wb")
        except OSError as err:
            raise InputError(f"cannot write the log: {err.strerror}", path=self.path) from err
        self._chunk_size = chunk_size
        self._chunk = bytearray()
        """The open chunk's records (uncompressed)."""
        self._chunk_topics: list[_Topic] = []
        """The topics with messages in the open chunk, in the order of their first one there."""
        self._schema_records: list[Schema] = []
        self._channel_records: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._message_start_ns = 0
        self._message_end_ns = 0
        self._schemas: dict[str, int] = {}
        self._topics: dict[str, _Topic] = {}
        self._first_messages: list[_Topic] = []
        """Topics in the order of their first message (the statistics' order, as mcap's)."""
        self._flush_interval_ns = flush_interval_ns
        self._last_flush_ns: int | None = None
        self._next_flush_ns: float = -1 if flush_interval_ns is not None else math.inf
        """The log time at which `write` flushes: with the first message (which only starts
        the clock), then `flush_interval_ns` after the last flush."""
        self._closed = False
        self.message_count = 0
        self._stream.write(MCAP0_MAGIC + _record(Header(profile=PROFILE, library=LIBRARY)))
        try:
            for name, data in (metadata or {}).items():
                self.add_metadata(name, data)
        except BaseException:
            self.close()
            raise

    # -- context manager
    def __enter__(self) -> McapLogWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    @property
    def closed(self) -> bool:
        return self._closed

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: the log is closed")

    def _add_to_chunk(self, record: bytes) -> None:
        """A schema or channel record into the open chunk (before the messages that need it)."""
        self._chunk += record
        if len(self._chunk) > self._chunk_size:
            self._finish_chunk()

    def _register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schema_records) + 1, name=name, encoding=encoding, data=data)
        self._schema_records.append(schema)
        self._add_to_chunk(_record(schema))
        return schema.id

    def _schema_id(self, msgtype: str) -> int:
        sid = self._schemas.get(msgtype)
        if sid is None:
            try:
                text = rosmsg.msgdef(msgtype)
            except (KeyError, ValueError) as err:
                raise ValueError(f"unknown message type {msgtype!r}") from err
            sid = self._register_schema(msgtype, SCHEMA_ENCODING, text.encode())
            self._schemas[msgtype] = sid
        return sid

    def _topic(self, topic: str, msgtype: str) -> _Topic:
        known = self._topics.get(topic)
        if known is not None:
            if known.msgtype != msgtype:
                raise ValueError(f"topic {topic!r} already carries {known.msgtype}, cannot write {msgtype}")
            return known
        channel = Channel(
            id=len(self._channel_records) + 1,
            topic=topic,
            message_encoding=MESSAGE_ENCODING,
            schema_id=self._schema_id(msgtype),
            metadata={"offered_qos_profiles": offered_qos(topic)},
        )
        self._channel_records.append(channel)
        self._add_to_chunk(_record(channel))
        known = self._topics[topic] = _Topic(channel.id, msgtype)
        return known

    def declare(self, topic: str, msgtype: str) -> None:
        """Register a topic before its first message: it is in the log even if none comes."""
        self._check_open()
        self._topic(topic, msgtype)

    def write(self, topic: str, msgtype: str, t_ns: int, payload: bytes) -> None:
        """Append one CDR-serialised message; log and publish time are both `t_ns`."""
        if self._closed:
            self._check_open()
        t = int(t_ns)
        if t < 0:
            raise ValueError(f"{topic}: log time must be >= 0 ns, got {t}")
        tp = self._topics.get(topic)
        if tp is None or tp.msgtype != msgtype:
            tp = self._topic(topic, msgtype)
        seq = tp.count
        tp.count = seq + 1
        if not seq:
            self._first_messages.append(tp)
        if type(payload) is not bytes:
            payload = bytes(payload)
        chunk = self._chunk
        entries = tp.entries
        if not entries:
            self._chunk_topics.append(tp)
        entries += (t, len(chunk))
        chunk += _MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIELDS + len(payload), tp.id, seq, t, t)
        chunk += payload
        self.message_count += 1
        if len(chunk) > self._chunk_size:
            self._finish_chunk()
        if t >= self._next_flush_ns:
            self._flush_on_time(t)

    def _flush_on_time(self, t: int) -> None:
        """Every `flush_interval_ns` of log time (from the first message's) flush."""
        assert self._flush_interval_ns is not None
        if self._last_flush_ns is not None:
            self.flush()
        self._last_flush_ns = t
        self._next_flush_ns = t + self._flush_interval_ns

    def write_msg(self, topic: str, t_ns: int, msg: object) -> None:
        """Serialise a rosbags message and append it (msgtype from the message)."""
        self.write(topic, rosmsg.msgtype_of(msg), t_ns, rosmsg.serialize(msg))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._check_open()
        record = _record(Metadata(name=name, metadata=_check_str_map(name, data)))
        offset = self._write_between_chunks(record)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(record), name=name))

    def add_attachment(
        self, name: str, media_type: str, data: bytes, *, log_time_ns: int = 0, create_time_ns: int = 0
    ) -> None:
        self._check_open()
        attachment = Attachment(
            create_time=int(create_time_ns),
            log_time=int(log_time_ns),
            name=name,
            media_type=media_type,
            data=bytes(data),
        )
        record = _record(attachment)
        offset = self._write_between_chunks(record)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=len(record),
                create_time=attachment.create_time,
                log_time=attachment.log_time,
                data_size=len(attachment.data),
                name=name,
                media_type=media_type,
            )
        )

    def _write_between_chunks(self, record: bytes) -> int:
        """A metadata or attachment record, written where the file is (between chunks, as mcap's
        Writer places them): its offset, for the summary's index."""
        offset = self._stream.tell()
        self._stream.write(record)
        return offset

    def _finish_chunk(self) -> None:
        """Write the open chunk and its message indexes; a chunk without messages stays open."""
        topics = self._chunk_topics
        if not topics:
            return
        data = bytes(self._chunk)
        start = min(min(tp.entries[0::2]) for tp in topics)
        end = max(max(tp.entries[0::2]) for tp in topics)
        if not self._chunk_indexes:
            self._message_start_ns, self._message_end_ns = start, end
        else:
            self._message_start_ns = min(self._message_start_ns, start)
            self._message_end_ns = max(self._message_end_ns, end)
        compressed = data if self._compress is None else self._compress(data)
        chunk = _record(
            Chunk(
                compression=self._compression,
                data=compressed,
                message_start_time=start,
                message_end_time=end,
                uncompressed_crc=zlib.crc32(data),
                uncompressed_size=len(data),
            )
        )
        chunk_start = self._stream.tell()
        index_start = chunk_start + len(chunk)
        offsets: dict[int, int] = {}
        indexes = bytearray()
        for tp in topics:
            offsets[tp.id] = index_start + len(indexes)
            indexes += _message_index(tp.id, tp.entries)
            tp.entries = []
        self._stream.write(chunk)
        self._stream.write(indexes)
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start,
                message_end_time=end,
                chunk_start_offset=chunk_start,
                chunk_length=len(chunk),
                message_index_offsets=offsets,
                message_index_length=len(indexes),
                compression=self._compression,
                compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )
        self._chunk = bytearray()
        self._chunk_topics = []

    def flush(self) -> None:
        """Finish the chunk in progress and hand everything to the OS (no fsync)."""
        self._check_open()
        self._finish_chunk()
        self._stream.flush()

    def _summary(self, summary_start: int) -> tuple[bytes, int]:
        """The summary section (starting at `summary_start`) and where its summary offsets start."""
        out = bytearray()
        offsets: list[SummaryOffset] = []
        groups: list[tuple[Opcode, list[McapRecord]]] = [
            (Opcode.SCHEMA, list(self._schema_records)),
            (Opcode.CHANNEL, list(self._channel_records)),
            (Opcode.STATISTICS, [self._statistics()]),
            (Opcode.CHUNK_INDEX, list(self._chunk_indexes)),
            (Opcode.ATTACHMENT_INDEX, list(self._attachment_indexes)),
            (Opcode.METADATA_INDEX, list(self._metadata_indexes)),
        ]
        for opcode, group in groups:
            group_start = len(out)
            for rec in group:
                out += _record(rec)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + group_start,
                    group_length=len(out) - group_start,
                )
            )
        offsets_start = summary_start + len(out)
        for offset in offsets:
            out += _record(offset)
        return bytes(out), offsets_start

    def _statistics(self) -> Statistics:
        counts = {tp.id: tp.count for tp in self._first_messages}
        return Statistics(
            message_count=self.message_count,
            schema_count=len(self._schema_records),
            channel_count=len(self._channel_records),
            attachment_count=len(self._attachment_indexes),
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._message_start_ns,
            message_end_time=self._message_end_ns,
            channel_message_counts=counts,
        )

    def _finish(self) -> None:
        """The last chunk, DataEnd, the summary, the footer and the closing magic."""
        self._finish_chunk()
        self._stream.write(_record(DataEnd(data_section_crc=0)))  # no data section CRC, as mcap
        summary_start = self._stream.tell()
        summary, offsets_start = self._summary(summary_start)
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, offsets_start)
        crc = zlib.crc32(footer_head, zlib.crc32(summary))  # the summary and the footer up to its CRC
        self._stream.write(summary)
        footer = Footer(summary_start=summary_start, summary_offset_start=offsets_start, summary_crc=crc)
        self._stream.write(_record(footer) + MCAP0_MAGIC)

    def close(self) -> None:
        """Write the summary and footer and close the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._finish()
        finally:
            self._stream.close()


# ------------------------------------------------------------------ tolerant reading


@dataclass(frozen=True)
class SalvageReport:
    messages: int
    complete: bool
    """True if the source ended with a proper footer (nothing was lost)."""
    error: str | None
    """What stopped the read early, if anything."""


@dataclass
class ScanStatus:
    """Filled in by `iter_records_tolerant` when it stops."""

    complete: bool = False
    """True once the footer was read (nothing was lost)."""
    error: str | None = None
    """What stopped the read early, if anything."""
    records: int = 0
    reason: str | None = None
    """The bare cause in `error` (e.g. `a compressed chunk does not decompress: ...`)."""
    data_end: bool = False
    """True once the DataEnd record was read: every message, schema, channel and metadata record
    is before it, so damage after it (in the summary section) loses none of them."""


def _describe(err: BaseException, *, at_end: bool) -> str:
    """One line for a reading error: a bad chunk says so, an empty message gives the class name.
    A record's fixed-size field that does not unpack is the end of the file where the reader
    got there (`at_end`: a file cut off), else a record shorter than its fields (a damaged
    length)."""
    if isinstance(err, EndOfFile | EOFError) and not str(err):
        return "unexpected end of file"
    if isinstance(err, struct_error) and str(err).startswith("unpack requires a buffer"):
        return "unexpected end of file" if at_end else f"a record shorter than its fields ({err})"
    text = str(err).splitlines()[0] if str(err) else type(err).__name__
    if isinstance(err, ZstdError | RuntimeError):
        return f"a compressed chunk does not decompress: {text}"
    return text


def _make_reader(f: IO[bytes]) -> McapReader:
    from mcap.reader import make_reader  # here: the writer process does not read logs

    return make_reader(f)


def _stream_reader(f: IO[bytes]) -> Iterator[McapRecord]:
    from mcap.stream_reader import StreamReader

    # the chunk CRCs too (rosbags checks them on intact files): an uncompressed or lz4 chunk
    # with changed bytes decodes, and only its CRC tells
    return StreamReader(f, skip_magic=False, validate_crcs=True).records


def iter_records_tolerant(path: Path, status: ScanStatus | None = None) -> Iterator[McapRecord]:
    """MCAP records of a possibly truncated file, in file order, stopping at the first damage.

    Streams (constant memory; chunks are broken up into their records). A damaged or missing
    tail -- also a chunk that does not decompress or a record that does not parse (READ_ERRORS)
    -- ends the iteration quietly and is reported in `status`; BagError if the file cannot be
    opened or does not even start like an MCAP file.
    """
    st = status if status is not None else ScanStatus()
    try:
        f = Path(path).open("rb")  # noqa: SIM115 (closed by the with below)
    except OSError as err:
        raise BagError(f"cannot read: {err.strerror}", path=path) from err
    with f:
        try:
            for record in _stream_reader(f):
                st.records += 1
                if isinstance(record, DataEnd):
                    st.data_end = True
                yield record
        except READ_ERRORS as err:
            st.reason = _describe(err, at_end=f.tell() >= os.fstat(f.fileno()).st_size)
            st.error = f"damaged or truncated after {st.records} records ({st.reason})"
            if st.records == 0:
                f.seek(0)
                if f.read(len(MCAP_MAGIC)) == MCAP_MAGIC:
                    size = f.seek(0, os.SEEK_END)
                    raise BagError(
                        f"an MCAP file truncated or damaged before the end of its first record "
                        f"({st.reason}; {size} bytes)",
                        path=path,
                    ) from err
                raise BagError(f"not an MCAP file ({st.reason})", path=path) from err
        else:
            st.complete = True


def salvage_mcap(src: Path, dst: Path) -> SalvageReport:
    """Rewrite what a (possibly hard-killed, footer-less) MCAP holds into a complete log `dst`.

    Schemas, channels, messages, metadata and attachments up to the first damaged record are
    kept; the last, partial chunk of a killed writer is dropped. `src` and `dst` must differ.
    """
    if Path(src).resolve() == Path(dst).resolve():
        raise InputError("salvage needs a destination different from the source", path=src)
    status = ScanStatus()
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    n = 0
    with McapLogWriter(dst, flush_interval_ns=None) as out:
        for rec in iter_records_tolerant(src, status):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, Message):
                ch = channels.get(rec.channel_id)
                if ch is None:
                    continue
                sc = schemas.get(ch.schema_id)
                if sc is None:
                    continue
                _write_raw(out, ch.topic, sc, rec)
                n += 1
            elif isinstance(rec, Metadata):
                out.add_metadata(rec.name, rec.metadata)
            elif isinstance(rec, Attachment):
                out.add_attachment(
                    rec.name,
                    rec.media_type,
                    rec.data,
                    log_time_ns=rec.log_time,
                    create_time_ns=rec.create_time,
                )
    return SalvageReport(messages=n, complete=status.complete, error=status.error)


def _write_raw(out: McapLogWriter, topic: str, schema: Schema, rec: Message) -> None:
    msgtype = schema.name
    if msgtype not in out._schemas:  # keep the source's own schema text
        out._schemas[msgtype] = out._register_schema(msgtype, schema.encoding, schema.data)
    out.write(topic, msgtype, rec.log_time, rec.data)


def read_metadata(path: Path) -> dict[str, dict[str, str]]:
    """The metadata records of an MCAP (name -> {key: value}); works on footer-less files too."""
    out: dict[str, dict[str, str]] = {}
    try:
        with Path(path).open("rb") as f:
            for m in _make_reader(f).iter_metadata():
                out[m.name] = dict(m.metadata)
        return out
    except OSError as err:
        raise BagError(f"cannot read: {err.strerror}", path=path) from err
    except READ_ERRORS:
        out.clear()
    for rec in iter_records_tolerant(path):
        if isinstance(rec, Metadata):
            out[rec.name] = dict(rec.metadata)
    return out


def read_attachment(path: Path, name: str) -> bytes | None:
    """The data of the first attachment called `name`, None if there is none."""
    try:
        with Path(path).open("rb") as f:
            for a in _make_reader(f).iter_attachments():
                if a.name == name:
                    return bytes(a.data)
        return None
    except OSError as err:
        raise BagError(f"cannot read: {err.strerror}", path=path) from err
    except READ_ERRORS:
        pass
    for rec in iter_records_tolerant(path):
        if isinstance(rec, Attachment) and rec.name == name:
            return bytes(rec.data)
    return None


__all__ = [
    "DEFAULT_CHUNK_SIZE",
    "DEFAULT_FLUSH_INTERVAL_NS",
    "LIBRARY",
    "McapLogWriter",
    "SalvageReport",
    "ScanStatus",
    "iter_records_tolerant",
    "read_attachment",
    "read_metadata",
    "salvage_mcap",
]
