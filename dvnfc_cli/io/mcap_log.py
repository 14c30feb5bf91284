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
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from struct import error as struct_error
from types import TracebackType
from typing import IO, Final

from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, DataEnd, McapRecord, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer
from zstandard import ZstdError  # mcap's own dependency for zstd chunks

from dvnfc_cli import __version__ as DVNFC_VERSION
from dvnfc_cli.errors import BagError, InputError
from dvnfc_cli.io import rosmsg

PROFILE: Final = "ros2"
SCHEMA_ENCODING: Final = "ros2msg"
MESSAGE_ENCODING: Final = "cdr"
LIBRARY: Final = f"dvnfc/{DVNFC_VERSION} {LIBRARY_IDENTIFIER}"
DEFAULT_CHUNK_SIZE: Final = 1024 * 1024
DEFAULT_FLUSH_INTERVAL_NS: Final = 1_000_000_000

_COMPRESSION: Final = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}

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
        self.path = Path(path)
        try:
            self._stream: IO[bytes] = self.path.open("wb")
        except OSError as err:
            raise InputError(f"cannot write the log: {err.strerror}", path=self.path) from err
        self._writer = Writer(
            self._stream,
            chunk_size=chunk_size,
            compression=_COMPRESSION[compression],
        )
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, tuple[int, str]] = {}
        self._sequence: dict[int, int] = {}
        self._flush_interval_ns = flush_interval_ns
        self._last_flush_ns: int | None = None
        self._closed = False
        self.message_count = 0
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

    def _schema_id(self, msgtype: str) -> int:
        sid = self._schemas.get(msgtype)
        if sid is None:
            try:
                text = rosmsg.msgdef(msgtype)
            except (KeyError, ValueError) as err:
                raise ValueError(f"unknown message type {msgtype!r}") from err
            sid = self._writer.register_schema(name=msgtype, encoding=SCHEMA_ENCODING, data=text.encode())
            self._schemas[msgtype] = sid
        return sid

    def _channel_id(self, topic: str, msgtype: str) -> int:
        known = self._channels.get(topic)
        if known is not None:
            cid, have = known
            if have != msgtype:
                raise ValueError(f"topic {topic!r} already carries {have}, cannot write {msgtype}")
            return cid
        cid = self._writer.register_channel(
            topic=topic, message_encoding=MESSAGE_ENCODING, schema_id=self._schema_id(msgtype)
        )
        self._channels[topic] = (cid, msgtype)
        self._sequence[cid] = 0
        return cid

    def declare(self, topic: str, msgtype: str) -> None:
        """Register a topic before its first message: it is in the log even if none comes."""
        self._check_open()
        self._channel_id(topic, msgtype)

    def write(self, topic: str, msgtype: str, t_ns: int, payload: bytes) -> None:
        """Append one CDR-serialised message; log and publish time are both `t_ns`."""
        self._check_open()
        t = int(t_ns)
        if t < 0:
            raise ValueError(f"{topic}: log time must be >= 0 ns, got {t}")
        cid = self._channel_id(topic, msgtype)
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        self._writer.add_message(
            channel_id=cid, log_time=t, data=bytes(payload), publish_time=t, sequence=seq
        )
        self.message_count += 1
        if self._flush_interval_ns is not None:
            if self._last_flush_ns is None:
                self._last_flush_ns = t
            elif t - self._last_flush_ns >= self._flush_interval_ns:
                self.flush()
                self._last_flush_ns = t

    def write_msg(self, topic: str, t_ns: int, msg: object) -> None:
        """Serialise a rosbags message and append it (msgtype from the message)."""
        self.write(topic, rosmsg.msgtype_of(msg), t_ns, rosmsg.serialize(msg))

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._check_open()
        self._writer.add_metadata(name, _check_str_map(name, data))

    def add_attachment(
        self, name: str, media_type: str, data: bytes, *, log_time_ns: int = 0, create_time_ns: int = 0
    ) -> None:
        self._check_open()
        self._writer.add_attachment(
            create_time=int(create_time_ns),
            log_time=int(log_time_ns),
            name=name,
            media_type=media_type,
            data=bytes(data),
        )

    def flush(self) -> None:
        """Finish the chunk in progress and hand everything to the OS (no fsync)."""
        self._check_open()
        self._writer.flush()  # type: ignore[no-untyped-call]

    def close(self) -> None:
        """Write the summary and footer and close the file. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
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


def _describe(err: BaseException) -> str:
    """One line for a reading error: a bad chunk says so, an empty message gives the class name."""
    if isinstance(err, EndOfFile | EOFError) and not str(err):
        return "unexpected end of file"
    text = str(err).splitlines()[0] if str(err) else type(err).__name__
    if isinstance(err, ZstdError | RuntimeError):
        return f"a compressed chunk does not decompress: {text}"
    return text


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
            for record in StreamReader(f, skip_magic=False).records:
                st.records += 1
                if isinstance(record, DataEnd):
                    st.data_end = True
                yield record
        except READ_ERRORS as err:
            st.reason = _describe(err)
            st.error = f"damaged or truncated after {st.records} records ({st.reason})"
            if st.records == 0:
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
        out._schemas[msgtype] = out._writer.register_schema(
            name=msgtype, encoding=schema.encoding, data=schema.data
        )
    out.write(topic, msgtype, rec.log_time, rec.data)


def read_metadata(path: Path) -> dict[str, dict[str, str]]:
    """The metadata records of an MCAP (name -> {key: value}); works on footer-less files too."""
    out: dict[str, dict[str, str]] = {}
    try:
        with Path(path).open("rb") as f:
            for m in make_reader(f).iter_metadata():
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
            for a in make_reader(f).iter_attachments():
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
