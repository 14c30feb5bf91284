"""Small ROS 2 bags written with rosbags for the replay tests, and a replay with a trace."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from cli_run import runner
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2

from dvnfc_cli.cli import app
from dvnfc_cli.io import rosmsg as rm


def write_ros2(
    path: Path,
    content: list[tuple[str, int, Any]],
    *,
    storage: StoragePlugin = StoragePlugin.SQLITE3,
    empty: tuple[tuple[str, str], ...] = (),
) -> Path:
    """A ROS 2 bag of (topic, log time ns, message) in time order; `empty`: (topic, type) pairs
    declared with no message."""
    with Writer2(path, version=9, storage_plugin=storage) as w:
        conns: dict[str, Any] = {}
        for topic, msgtype in empty:
            conns[topic] = w.add_connection(topic, msgtype, typestore=rm.TYPESTORE)
        for topic, t, msg in sorted(content, key=lambda x: x[1]):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msg.__msgtype__, typestore=rm.TYPESTORE)
            w.write(conns[topic], t, rm.serialize(msg))
    return path


def replay_traced(bag: Path, out: Path, *args: str) -> tuple[Any, dict[str, Any], list[dict[str, Any]]]:
    """`dvnfc replay bag BAG --out OUT --trace OUT.jsonl ARGS` (must succeed): (click result,
    summary.json, trace lines)."""
    trace = out.with_suffix(".jsonl")
    result = runner.invoke(app, ["replay", "bag", str(bag), "--out", str(out), "--trace", str(trace), *args])
    assert result.exit_code == 0, result.stderr
    summary = json.loads((out / "summary.json").read_text())
    lines = [json.loads(x) for x in trace.read_text().splitlines()]
    return result, summary, lines
