"""`dvnfc replay bag BAG --list`: what a log holds and which streams a replay would use.

`list_log(path, topics_map)` returns a JSON-able dict (printed as is with `--json`);
`format_listing(d)` renders it for a terminal. Damage is not an error here: a truncated bag is
listed with what could be read and a warning saying where it stops.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from dvnfc_cli.core.geometry import rot_to_quat
from dvnfc_cli.io.bag_reader import open_log
from dvnfc_cli.io.discovery import (
    discover_streams,
    find_camera_mounts,
    load_topic_map,
)
from dvnfc_cli.io.run_log import recorded_camera_mounts


def list_log(
    path: str | Path,
    topics_map: str | Path | Mapping[str, Any] | None = None,
    *,
    camera_mounts: bool = True,
) -> dict[str, Any]:
    """Topics, types, counts, time range, metadata names and the stream map of one log.

    `topics_map`: a --topics YAML file (or its loaded mapping). `camera_mounts`: also read tf
    for the camera mounts (reads /tf_static and the start of /tf).
    """
    if topics_map is None:
        mapping, map_file = None, None
    elif isinstance(topics_map, Mapping):
        mapping, map_file = dict(topics_map), "<topics map>"
    else:
        mapping, map_file = load_topic_map(topics_map), str(topics_map)
    with open_log(path) as reader:
        topics = reader.topics()
        smap = discover_streams(topics, mapping, map_file=map_file, log_path=path, reader=reader)
        mounts: dict[str, dict[str, Any]] = {
            uid: {  # a dvnfc log's own: what the replay uses
                "source": "recorded",
                "base_frame": None,
                "camera_frame": None,
                "p_body_cam_m": [float(v) for v in p],
                "q_xyzw": [float(v) for v in rot_to_quat(R)],
            }
            for uid, (R, p) in recorded_camera_mounts(reader).items()
        }
        if camera_mounts and any(uid not in mounts for uid in smap.uavs):  # tf, as the replay reads it
            for uid, m in find_camera_mounts(reader, smap).items():
                mounts.setdefault(uid, {**m.to_dict(), "source": "tf"})
        time_range = reader.time_range_ns()
        warnings = [*reader.notes]
        if reader.damage is not None:
            warnings.append(f"damaged: {reader.damage} (listed what could be read)")
        warnings += list(smap.warnings)
        metadata = reader.metadata()
        return {
            "path": str(path),
            "format": reader.format.value,
            "message_count": sum(t.count for t in topics),
            "start_ns": None if time_range is None else time_range[0],
            "end_ns": None if time_range is None else time_range[1],
            "duration_s": None if time_range is None else (time_range[1] - time_range[0]) / 1e9,
            "topics": [
                {"name": t.name, "type": t.msgtype, "count": t.count, "connections": t.connections}
                for t in topics
            ],
            "metadata": sorted(metadata),
            "dvnfc_version": metadata.get("dvnfc", {}).get("version"),
            "mapping": smap.to_dict(),
            "mapping_description": smap.describe(),
            "camera_mounts": dict(sorted(mounts.items())),
            "damaged": reader.damage is not None,
            "warnings": warnings,
        }


def format_listing(d: Mapping[str, Any]) -> str:
    """A human-readable listing of `list_log`'s result."""
    lines = [f"{d['path']}  ({d['format']}, {d['message_count']} messages)"]
    if d.get("start_ns") is not None:
        t0, t1 = d["start_ns"] / 1e9, d["end_ns"] / 1e9
        lines.append(f"time: {t0:.3f} .. {t1:.3f} s  (duration {d['duration_s']:.3f} s)")
    if d.get("metadata"):
        ver = f", dvnfc {d['dvnfc_version']}" if d.get("dvnfc_version") else ""
        lines.append(f"metadata: {', '.join(d['metadata'])}{ver}")
    topics = d.get("topics", [])
    if topics:
        w_name = max(len("topic"), *(len(t["name"]) for t in topics))
        w_type = max(len("type"), *(len(t["type"]) for t in topics))
        lines.append("")
        lines.append(f"{'topic':<{w_name}}  {'type':<{w_type}}  {'count':>7}  conns")
        for t in topics:
            lines.append(
                f"{t['name']:<{w_name}}  {t['type']:<{w_type}}  {t['count']:>7}  {t['connections']:>5}"
            )
    else:
        lines.append("no topics")
    lines.append("")
    lines.append(d.get("mapping_description", ""))
    for uid, m in d.get("camera_mounts", {}).items():
        p = ", ".join(f"{v:.3f}" for v in m["p_body_cam_m"])
        q = ", ".join(f"{v:.3f}" for v in m["q_xyzw"])
        where = (
            "recorded in the log"
            if m.get("source") == "recorded"
            else f"tf {m['base_frame']} -> {m['camera_frame']}"
        )
        lines.append(f"  {uid} camera mount ({where}): p [{p}] m, q [{q}]")
    return "\n".join(lines)


def listing_warnings(d: Mapping[str, Any]) -> list[str]:
    """`list_log`'s warnings that the listing's text does not already hold (the stream mapping's
    are in its description), for stderr: a damaged log, notes on how it was read."""
    described = d.get("mapping", {}).get("warnings", [])
    return [w for w in d.get("warnings", []) if w not in described]


__all__ = ["format_listing", "list_log", "listing_warnings"]
