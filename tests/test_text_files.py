"""Files a user names are read up to a bound of their kind: /dev/zero, a FIFO fed forever or a
huge file named by mistake is one error line, not the whole machine's memory (exit 137)."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from dvnfc_cli.cli import app
from dvnfc_cli.errors import InputError
from dvnfc_cli.io import text_files
from dvnfc_cli.io.text_files import FileTooLarge, read_text
from dvnfc_cli.score.golden import load_tolerance
from dvnfc_cli.sweep.plan import MAX_SEEDS, parse_seeds

DATASET = Path(__file__).resolve().parents[1] / "datasets" / "tower_10s" / "run.mcap"


def test_read_text_stops_one_byte_past_its_bound(tmp_path: Path) -> None:
    f = tmp_path / "f.txt"
    f.write_text("0123456789")
    assert read_text(f, max_bytes=10) == "0123456789"
    with pytest.raises(FileTooLarge) as info:
        read_text(f, max_bytes=9)
    assert info.value.strerror == "larger than 0 MiB, which no such file is"
    with pytest.raises(FileTooLarge):
        read_text(Path("/dev/zero"), max_bytes=1 << 20)  # endless: read up to the bound only
    (tmp_path / "bin").write_bytes(b"\xff\xfe")
    with pytest.raises(UnicodeDecodeError):
        read_text(tmp_path / "bin", max_bytes=10)


def test_an_endless_topic_map_is_one_line() -> None:
    result = CliRunner().invoke(app, ["replay", "bag", str(DATASET), "--topics", "/dev/zero", "--list"])
    assert result.exit_code == 2, result.output
    assert (
        result.stderr
        == "dvnfc: error: /dev/zero: cannot read the topic map: larger than 16 MiB, which no such file is\n"
    )


def test_an_endless_reference_trajectory_is_one_line(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(text_files, "MAX_TRAJECTORY_BYTES", 1 << 20)  # the test reads 1 MiB, not 512
    tum = tmp_path / "a.tum"
    tum.write_text("1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n3.0 2 1 0 0 0 0 1\n")
    result = CliRunner().invoke(app, ["score", str(tum), "--against", "/dev/zero"])
    assert result.exit_code == 2, result.output
    assert result.stderr == "dvnfc: error: /dev/zero: cannot read: larger than 1 MiB, which no such file is\n"


def test_seed_ranges_past_the_bound_are_refused_before_they_are_listed() -> None:
    assert len(parse_seeds(f"0:{MAX_SEEDS}")) == MAX_SEEDS
    with pytest.raises(InputError, match=r"--seeds: more than 100000 seeds in '0:99999999999'"):
        parse_seeds("0:99999999999")
    with pytest.raises(InputError, match="more than"):
        parse_seeds(f"0:{MAX_SEEDS},{MAX_SEEDS}")


def test_a_tolerance_file_that_is_a_directory_is_refused(tmp_path: Path) -> None:
    assert load_tolerance(tmp_path / "tolerance.yaml") == load_tolerance(
        tmp_path / "none.yaml"
    )  # absent: defaults
    (tmp_path / "tolerance.yaml").mkdir()
    with pytest.raises(InputError, match="cannot read tolerances: not a file"):
        load_tolerance(tmp_path / "tolerance.yaml")


def test_a_fifo_without_a_writer_reads_as_empty_and_one_with_one_reads_once(tmp_path: Path) -> None:
    """`--topics fifo` and `score --against fifo` waited forever for a writer; `<(command)` (a pipe
    with a writer) still works, read once."""
    import os
    import threading

    fifo = tmp_path / "f"
    os.mkfifo(fifo)
    assert read_text(fifo, max_bytes=100) == ""
    result = CliRunner().invoke(app, ["score", str(tmp_path / "missing.tum"), "--against", str(fifo)])
    assert result.exit_code == 2
    tum = tmp_path / "a.tum"
    tum.write_text("1.0 0 0 0 0 0 0 1\n2.0 1 0 0 0 0 0 1\n3.0 2 1 0 0 0 0 1\n")
    result = CliRunner().invoke(app, ["score", str(tum), "--against", str(fifo)])
    assert result.exit_code == 2 and "no poses" in result.stderr

    def feed() -> None:
        with open(fifo, "w") as w:  # blocks until the reader has opened it
            w.write(tum.read_text())

    writer = threading.Thread(target=feed)
    writer.start()
    try:
        import time

        time.sleep(0.2)  # the writer is waiting in open(): the reader finds it there
        result = CliRunner().invoke(app, ["score", str(tum), "--against", str(fifo), "--json"])
    finally:
        writer.join(timeout=10)
    assert result.exit_code == 0, result.output


def test_a_device_given_as_a_profile_is_named_for_what_it_is(tmp_path: Path) -> None:
    from dvnfc_cli.io.profiles import load_profile

    with pytest.raises(InputError, match=r"profile /dev/null: is not a regular file \(a device or a pipe\)"):
        load_profile("/dev/null")
    with pytest.raises(InputError, match="is a directory, not a profile file"):
        load_profile(str(tmp_path))
