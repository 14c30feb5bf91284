"""The HTML report: self-contained (no external resource), metrics table with pass/fail, plots
embedded; loaded in headless Chromium where it is installed (Debian's `chromium`, as `.ci/run`)."""

from __future__ import annotations

import base64
import subprocess
from html.parser import HTMLParser
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from dvnfc_cli.scenario import default_scenario_path, load_scenario
from dvnfc_cli.score.report import render_report, write_report

CHROMIUM = Path("/usr/bin/chromium")


def _png(path: Path, color: tuple[int, int, int]) -> Path:
    img = np.zeros((40, 60, 3), np.uint8)
    img[:] = color
    ok, buf = cv2.imencode(".png", img)
    assert ok
    path.write_bytes(buf.tobytes())
    return path


def _result() -> dict[str, Any]:
    return {
        "run": "runs/x",
        "kind": "run",
        "scenario": "tower_inspection",
        "camera": "geometric",
        "metrics": {"visibility_any": 0.98, "human_rmse_m": 0.12, "collisions": 0, "settling_time_s": None},
        "pass": False,
        "failures": [
            {"metric": "visibility_any", "value": 0.98, "bound": ">= 0.99", "excess": 0.01, "check": "expect"}
        ],
        "per_uav": {"uav1": {"human_rmse_m": 0.1, "human_error_max_m": 0.3, "estimates": 10}},
        "ape": {
            "rmse": 0.1,
            "mean": 0.09,
            "median": 0.08,
            "std": 0.02,
            "min": 0.0,
            "max": 0.3,
            "sse": 1.0,
            "n_matched": 10,
        },
        "against": {"reference": "ref.tum", "estimate": "est <b>", "align": "se3"},
    }


class _Doc(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: list[tuple[str, dict[str, str | None]]] = []
        self.table: str | None = None
        self.rows: dict[str, list[list[str]]] = {}
        self._cells: list[str] | None = None
        self._text: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        a = dict(attrs)
        self.tags.append((tag, a))
        if tag == "table":
            self.table = a.get("id")
            self.rows[str(self.table)] = []
        elif tag == "tr":
            self._cells = []
        elif tag in ("td", "th"):
            self._text = []

    def handle_endtag(self, tag: str) -> None:
        if tag in ("td", "th") and self._cells is not None:
            self._cells.append("".join(self._text).strip())
        elif tag == "tr" and self._cells is not None and self.table is not None:
            self.rows[str(self.table)].append(self._cells)
            self._cells = None

    def handle_data(self, data: str) -> None:
        self._text.append(data)


def _check_document(html: str, n_plots: int) -> _Doc:
    doc = _Doc()
    doc.feed(html)
    metrics = doc.rows["metrics"]
    assert metrics[0] == ["metric", "value", "expect", "golden", "status"]
    body = {r[0]: r for r in metrics[1:]}
    assert set(body) == {"visibility_any", "human_rmse_m", "collisions", "settling_time_s"}
    assert body["visibility_any"][1] == "0.98" and body["visibility_any"][-1] == "FAIL"
    assert body["visibility_any"][2] == ">= 0.99"  # the scenario's own expectation
    assert body["collisions"][-1] == "pass" and body["settling_time_s"][1] == "null"
    assert doc.rows["failures"][1][1:] == ["visibility_any", "0.98", ">= 0.99", "0.01"]
    assert doc.rows["ape"][1][0] == "0.1"
    imgs = [a for t, a in doc.tags if t == "img"]
    assert len(imgs) == n_plots
    for a in imgs:
        src = str(a["src"])
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [a for t, a in doc.tags if t in ("script", "link", "iframe")]
    return doc


def test_report_is_self_contained_with_table_and_plots(tmp_path: Path) -> None:
    sc = load_scenario(default_scenario_path())
    plots = [("run", _png(tmp_path / "a.png", (0, 0, 255))), ("cmp", _png(tmp_path / "b.png", (0, 255, 0)))]
    html = render_report(_result(), scenario=sc, plots=plots)
    doc = _check_document(html, 2)
    assert "http://" not in html and "https://" not in html
    assert "est &lt;b&gt;" in html  # text is escaped
    scen = {r[0]: r[1] for r in doc.rows["scenario"]}
    assert scen["name"] == "tower_inspection" and scen["seed"] == "0" and scen["camera"] == "geometric"
    assert scen["controller"] == "dvnfc, standoff 5 m" and scen["UAVs"].startswith(
        "uav1 at [-4.0, -3.0, 0.2]"
    )


@pytest.mark.skipif(not CHROMIUM.exists(), reason="/usr/bin/chromium is not installed (the CI installs it)")
def test_report_loads_in_headless_chromium(tmp_path: Path) -> None:
    sc = load_scenario(default_scenario_path())
    plots = [("run", _png(tmp_path / "a.png", (255, 0, 0))), ("cmp", _png(tmp_path / "b.png", (0, 0, 0)))]
    out = write_report(tmp_path / "report.html", _result(), scenario=sc, plots=plots)
    for p in plots:  # offline and self-contained: the page does not need the PNG files
        p[1].unlink()
    profile = tmp_path / "profile"
    proc = subprocess.run(
        [
            str(CHROMIUM),
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            f"--user-data-dir={profile}",
            "--dump-dom",
            out.resolve().as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    _check_document(proc.stdout, 2)


def test_a_report_under_a_file_says_which_file_is_in_the_way(tmp_path: Path) -> None:
    from dvnfc_cli.errors import InputError

    blocker = tmp_path / "afile"
    blocker.write_text("x")
    with pytest.raises(InputError) as info:
        write_report(blocker / "r.html", _result(), scenario=load_scenario(default_scenario_path()), plots=[])
    assert (
        str(info.value)
        == f"{blocker / 'r.html'}: cannot write the report: {blocker} is a file, not a directory"
    )
