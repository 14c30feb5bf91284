"""Output files are replaced whole (io/atomic.py): a write that stops half way, by an error or a
Ctrl-C, leaves the old file as it was and no temporary behind."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from synthetic_run import synthetic_run

from dvnfc_cli.io import atomic
from dvnfc_cli.score import plots


def test_a_complete_write_replaces_the_file(tmp_path: Path) -> None:
    target = tmp_path / "out.json"
    target.write_text("old\n")
    atomic.write_text(target, "new\n")
    assert target.read_text() == "new\n"
    atomic.write_bytes(target, b"\x00\x01")
    assert target.read_bytes() == b"\x00\x01"
    assert [p.name for p in tmp_path.iterdir()] == ["out.json"]


@pytest.mark.parametrize("stop", [KeyboardInterrupt, OSError])
def test_a_write_that_stops_half_way_keeps_the_old_file(tmp_path: Path, stop: type[BaseException]) -> None:
    target = tmp_path / "plot.png"
    target.write_bytes(b"the old plot")
    with pytest.raises(stop), atomic.replacing(target) as tmp:
        tmp.write_bytes(b"half of a new")
        raise stop
    assert target.read_bytes() == b"the old plot"
    assert [p.name for p in tmp_path.iterdir()] == ["plot.png"]


def test_a_plot_interrupted_while_it_is_encoded_keeps_the_old_png(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """`score --plot` over an existing PNG, stopped inside matplotlib's PNG writer: the old PNG
    stays (it used to be left as a 54-byte header)."""
    target = tmp_path / "run.png"
    run = synthetic_run()
    plots.plot_run(run.data, run.scenario, target)
    before = target.read_bytes()

    def stopped_writer(*args: object, **kwargs: object) -> None:
        fname = args[1] if len(args) > 1 else kwargs.get("fname")
        Path(str(fname)).write_bytes(before[:54])
        raise KeyboardInterrupt

    monkeypatch.setattr(plots.Figure, "savefig", lambda self, fname, **kw: stopped_writer(self, fname))
    with pytest.raises(KeyboardInterrupt):
        plots.plot_run(run.data, run.scenario, target)
    assert target.read_bytes() == before and len(before) > 1000
    assert np.frombuffer(before[:8], np.uint8).tolist() == [137, 80, 78, 71, 13, 10, 26, 10]
    assert [p.name for p in tmp_path.iterdir()] == ["run.png"]


def test_a_name_at_the_length_limit_still_gets_a_temporary(tmp_path: Path) -> None:
    target = tmp_path / ("p" * 251 + ".png")  # 255 bytes: `.NAME.PID.tmp` would not fit
    atomic.write_bytes(target, b"x")
    assert target.read_bytes() == b"x" and [p.name for p in tmp_path.iterdir()] == [target.name]


def test_a_directory_is_replaced_whole_or_not_at_all(tmp_path: Path) -> None:
    d = tmp_path / "g"
    d.mkdir()
    (d / "a.csv").write_text("old a\n")
    (d / "keep.txt").write_text("kept\n")
    (d / "keep.txt").chmod(0o444)  # a read-only file of the user's is copied, and the copy removed
    with pytest.raises(RuntimeError), atomic.replacing_dir(d) as staging:
        (staging / "a.csv").write_text("new a\n")
        raise RuntimeError("a failed update")
    assert (d / "a.csv").read_text() == "old a\n" and sorted(p.name for p in tmp_path.iterdir()) == ["g"]
    with atomic.replacing_dir(d) as staging:
        assert (staging / "keep.txt").read_text() == "kept\n"
        (staging / "a.csv").write_text("new a\n")
    assert (d / "a.csv").read_text() == "new a\n" and (d / "keep.txt").read_text() == "kept\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g"]
    with atomic.replacing_dir(tmp_path / "fresh") as staging:  # no directory yet: an empty one
        assert list(staging.iterdir()) == []
        (staging / "x").write_text("x")
    assert (tmp_path / "fresh" / "x").read_text() == "x"
