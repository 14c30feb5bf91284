"""Copies of an MCAP log with some of it changed, for the tests of damaged and cut-short logs."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path

from mcap.reader import make_reader
from mcap.writer import Writer


def rewrite_mcap(
    src: Path,
    dst: Path,
    *,
    metadata: Mapping[str, dict[str, str]] | None = None,
    drop_topic: Callable[[str], bool] = lambda t: False,
    keep_log_time: Callable[[int], bool] = lambda t_ns: True,
) -> Path:
    """`src` copied message for message into a complete MCAP `dst`: metadata records first (as
    dvnfc writes them), those named in `metadata` replaced; the topics for which `drop_topic`
    is true and the messages whose log time `keep_log_time` refuses left out."""
    with src.open("rb") as f_in, dst.open("wb") as f_out:
        reader = make_reader(f_in)
        summary = reader.get_summary()
        assert summary is not None
        w = Writer(f_out)
        w.start(profile=reader.get_header().profile, library="test")
        for meta in reader.iter_metadata():
            w.add_metadata(meta.name, (metadata or {}).get(meta.name, meta.metadata))
        schema_ids = {
            sid: w.register_schema(s.name, s.encoding, s.data) for sid, s in summary.schemas.items()
        }
        channel_ids = {
            cid: w.register_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata)
            for cid, c in summary.channels.items()
            if not drop_topic(c.topic)
        }
        for _schema, channel, msg in reader.iter_messages(log_time_order=False):
            if channel.id in channel_ids and keep_log_time(msg.log_time):
                w.add_message(channel_ids[channel.id], msg.log_time, msg.data, msg.publish_time, msg.sequence)
        w.finish()
    return dst
