"""A sweep whose driver is killed outright (SIGKILL: no handler runs) leaves no pool worker
behind: each sees its driver gone, stops its job (finalised, partial) and exits."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest


def _children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow  # a sweep's pool comes up and is orphaned
def test_the_workers_of_a_killed_sweep_exit(tmp_path: Path) -> None:
    out = tmp_path / "sw"
    argv = ["sweep", "tower_inspection", "--camera", "geometric", "--duration", "60", "--seeds", "0:4"]
    driver = subprocess.Popen(
        [sys.executable, "-m", "dvnfc_cli.cli", *argv, "--workers", "2", "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while not list(out.glob("runs/*/*/seed-*/run.mcap")) and time.monotonic() < deadline:
            time.sleep(0.2)  # the jobs are running
        workers = [p for p in _children(driver.pid) if "spawn" in Path(f"/proc/{p}/cmdline").read_text()]
        assert workers, "no pool worker found"
    finally:
        driver.send_signal(signal.SIGKILL)
        driver.wait()
    deadline = time.monotonic() + 60
    while any(_alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.2)
    left = [p for p in workers if _alive(p)]
    for p in left:  # never leave them running on the machine
        os.kill(p, signal.SIGKILL)
    assert not left, f"workers {left} outlived their driver"
