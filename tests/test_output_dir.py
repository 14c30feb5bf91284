"""An output directory is held by one command at a time (an flock on the directory itself): a
second sweep or compare into a sweep's --out, or a second simulate or replay into a run
directory, is one line and exit 2, and nothing is left behind."""

from __future__ import annotations

from pathlib import Path

import pytest
from cli_run import dvnfc
from sweep_cli import FAST

from dvnfc_cli.errors import InputError
from dvnfc_cli.io.output_dir import claimed_output_dir


def test_a_claimed_directory_is_created_held_and_released(tmp_path: Path) -> None:
    out = tmp_path / "a" / "b"
    with claimed_output_dir(out):
        assert out.is_dir()
        busy = pytest.raises(
            InputError, match=r"another dvnfc sweep or compare is writing into this output directory"
        )
        with busy, claimed_output_dir(out):
            pass
    with claimed_output_dir(out):  # released at the end of the block
        pass
    assert list(out.iterdir()) == []  # no lock file


def test_released_when_the_block_raises(tmp_path: Path) -> None:
    with pytest.raises(RuntimeError), claimed_output_dir(tmp_path / "o"):
        raise RuntimeError("a failed run")
    with claimed_output_dir(tmp_path / "o"):
        pass


def test_a_file_in_the_way_is_refused(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    with (
        pytest.raises(InputError, match="not a directory"),
        claimed_output_dir(tmp_path / "f"),
    ):
        pass
    blocked = pytest.raises(InputError, match="f is a file, not a directory")
    with blocked, claimed_output_dir(tmp_path / "f" / "sub"):
        pass


@pytest.mark.parametrize(
    "argv",
    [
        ("sweep", "tower_inspection", *FAST),
        ("compare", "tower_inspection", "--camera", "geometric", "--duration", "2", "--seeds", "0"),
    ],
)
def test_a_second_command_into_a_busy_directory_exits_2_and_runs_nothing(
    tmp_path: Path, argv: tuple[str, ...]
) -> None:
    out = tmp_path / "busy"
    with claimed_output_dir(out):  # as a first command still running holds it
        code, _, err = dvnfc(*argv, "--out", str(out))
    assert code == 2, err
    assert err.strip() == (
        f"dvnfc: error: {out}: another dvnfc sweep or compare is writing into this output directory (--out): "
        "wait for it to finish, or choose another --out"
    )
    assert list(out.iterdir()) == []  # not even the manifest


@pytest.mark.parametrize("force", [False, True])
def test_a_simulate_into_a_run_directory_in_use_exits_2(tmp_path: Path, force: bool) -> None:
    from dvnfc_cli.commands.simulate import claim_run_dir

    out = tmp_path / "run"
    with claim_run_dir(out):  # a first simulate (or replay) still writing it
        argv = ("simulate", "--camera", "geometric", "--duration", "0.5", "--out", str(out))
        code, _, err = dvnfc(*argv, *(("--force",) if force else ()))
    assert code == 2, err
    assert err.strip() == (
        f"dvnfc: error: {out}: another dvnfc command is writing into this run directory "
        "(--out): wait for it to finish, or choose another --out"
    )
    assert list(out.iterdir()) == []


def test_a_replay_into_a_run_directory_in_use_exits_2(tmp_path: Path) -> None:
    from dvnfc_cli.commands.simulate import claim_run_dir

    dataset = Path(__file__).resolve().parents[1] / "datasets" / "tower_10s" / "run.mcap"
    out = tmp_path / "run"
    with claim_run_dir(out):
        code, _, err = dvnfc("replay", "bag", str(dataset), "--out", str(out), "--force")
    assert code == 2, err
    assert "another dvnfc command is writing into this run directory" in err
    assert list(out.iterdir()) == []
