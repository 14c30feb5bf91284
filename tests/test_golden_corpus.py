"""CI regression gate: `dvnfc golden check` over every scenario of the corpus that has a golden
(golden/<scenario>/ in the repository). Each re-runs the whole scenario: slow."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from cli_run import dvnfc

from dvnfc_cli.score.golden import list_goldens

REPO = Path(__file__).resolve().parent.parent
GOLDEN_ROOT = REPO / "golden"
GOLDENS = [p.name for p in list_goldens(GOLDEN_ROOT)]


def test_the_corpus_has_goldens() -> None:
    assert "tower_inspection" in GOLDENS


@pytest.mark.slow
@pytest.mark.parametrize("scenario", GOLDENS)
def test_golden_check(scenario: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(REPO)  # the corpus is ./scenarios, the goldens ./golden
    code, out, err = dvnfc(
        "golden", "check", scenario, "--golden-dir", str(GOLDEN_ROOT), "--out", str(tmp_path), "--json"
    )
    doc = json.loads(out) if out.strip().startswith("{") else {}
    assert code == 0, (err, json.dumps(doc.get("failed"), indent=1))
    assert doc["checked"] == [scenario] and doc["failed"] == []
