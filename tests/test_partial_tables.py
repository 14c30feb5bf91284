"""An interrupted sweep or comparison says so in the files it leaves, not only on stderr: its
tables hold the finished runs, and sweep.json / compare.json / compare.md say how many of how
many; the same command again finishes it and the marks go."""

from __future__ import annotations

import json
from collections.abc import Generator, Sequence
from pathlib import Path

import pytest

from dvnfc_cli.commands import compare as compare_cmd
from dvnfc_cli.commands import sweep as sweep_cmd
from dvnfc_cli.errors import Interrupted
from dvnfc_cli.sweep.executors import LocalExecutor
from dvnfc_cli.sweep.worker import JobResult, JobSpec, run_job


class _StopsAfterOne(LocalExecutor):
    """The local executor, but it runs the first job in this process, then is stopped like a Ctrl-C."""

    def run(self, specs: Sequence[JobSpec]) -> Generator[JobResult, None, None]:
        yield run_job(specs[0])
        raise KeyboardInterrupt


@pytest.mark.slow  # a sweep's closed-loop runs
def test_an_interrupted_sweep_says_partial_in_sweep_json(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "sw"
    req = sweep_cmd.SweepRequest(
        scenarios=("tower_inspection",), out_dir=out, seeds="0:2", camera="geometric", duration_s=1.0
    )
    monkeypatch.setattr(sweep_cmd, "make_executor", lambda *a, **k: _StopsAfterOne())
    with pytest.raises(Interrupted) as stop:
        sweep_cmd.run_sweep(req)
    manifest = json.loads((out / "sweep.json").read_text())
    assert (manifest["jobs"], manifest["finished"], manifest["partial"]) == (2, 1, True)
    assert stop.value.partial_summary is not None  # what --json prints before the exit 130
    assert (stop.value.partial_summary["finished"], stop.value.partial_summary["partial"]) == (1, True)
    monkeypatch.undo()
    sweep_cmd.run_sweep(req)  # the rest
    manifest = json.loads((out / "sweep.json").read_text())
    assert (manifest["jobs"], manifest["finished"], manifest["partial"]) == (2, 2, False)


def test_an_interrupted_compare_says_partial_in_its_json_and_markdown(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "cmp"
    req = compare_cmd.CompareRequest(
        scenarios=("tower_inspection",), variants="dvnfc", seeds="0:2", duration_s=1.0, out_dir=out, workers=1
    )
    real = compare_cmd.run_job
    ran: list[object] = []

    def stops_after_one(job: compare_cmd.CompareJob) -> compare_cmd.CompareRow:
        if ran:
            raise KeyboardInterrupt
        ran.append(job)
        return real(job)

    monkeypatch.setattr(compare_cmd, "run_job", stops_after_one)
    with pytest.raises(Interrupted) as stop:
        compare_cmd.run_compare(req)
    report = json.loads((out / "compare.json").read_text())
    assert (report["jobs"], report["finished"], report["partial"]) == (2, 1, True)
    assert stop.value.partial_summary == report  # what --json prints before the exit 130
    assert "**Interrupted: 1 of 2 runs finished.**" in (out / "compare.md").read_text()
    monkeypatch.undo()
    compare_cmd.run_compare(req)
    report = json.loads((out / "compare.json").read_text())
    assert (report["jobs"], report["finished"], report["partial"]) == (2, 2, False)
    assert "Interrupted" not in (out / "compare.md").read_text()


def test_a_compare_under_way_says_so_in_compare_json(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """Killed outright (no handler runs), a compare left an earlier complete report in place."""
    out = tmp_path / "cmp"
    req = compare_cmd.CompareRequest(
        scenarios=("tower_inspection",), variants="dvnfc", seeds="0", duration_s=1.0, out_dir=out, workers=1
    )
    compare_cmd.run_compare(req)
    seen: list[dict[str, object]] = []

    def look(job: compare_cmd.CompareJob) -> compare_cmd.CompareRow:
        seen.append(json.loads((out / "compare.json").read_text()))
        raise SystemExit(137)  # as a SIGKILL would leave it: nothing after this point runs

    monkeypatch.setattr(compare_cmd, "run_job", look)
    with pytest.raises(SystemExit):
        compare_cmd.run_compare(compare_cmd.CompareRequest(**{**req.__dict__, "seeds": "0:2"}))
    assert seen == [{"jobs": 2, "finished": None, "partial": True}]
    # the earlier report's markdown says so too, and the next whole comparison clears it
    assert (out / "compare.md").read_text().startswith(compare_cmd.UNDER_WAY)
    monkeypatch.undo()
    compare_cmd.run_compare(compare_cmd.CompareRequest(**{**req.__dict__, "seeds": "0:2"}))
    assert "under way" not in (out / "compare.md").read_text()
