"""The README's two commands: CI runs exactly its test command; both are complete set-ups."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _bash_blocks(text: str) -> list[str]:
    return [b.strip() for b in re.findall(r"```bash\n(.*?)```", text, flags=re.S)]


def test_ci_runs_exactly_the_readme_test_command() -> None:
    blocks = _bash_blocks((ROOT / "README.md").read_text())
    main_job, tests = blocks[0], blocks[1]
    assert main_job.endswith("dvnfc simulate") and "pip install" in main_job
    assert "pytest" in tests and "pip install" in tests
    ci_lines = [ln.strip() for ln in (ROOT / ".ci" / "run").read_text().splitlines() if ln.strip()]
    assert ci_lines[-1] == tests


def test_pyproject_extras_named_in_the_readme_exist() -> None:
    text = (ROOT / "pyproject.toml").read_text()
    for extra in ("test", "parity", "cluster"):
        assert re.search(rf"^{extra} = \[", text, flags=re.M), extra
