"""`dvnfc score RUN --report report.html`: one self-contained page that opens offline.

No external resource of any kind: inline CSS, no script, the plots embedded as base64 PNG
`data:` URIs. The page renders the result document of `dvnfc score --json` (metrics, failures,
golden deviations, APE) plus a summary of the scenario that ran.
"""

from __future__ import annotations

import base64
import html
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from dvnfc_cli import __version__
from dvnfc_cli.config import Scenario
from dvnfc_cli.errors import InputError
from dvnfc_cli.io import atomic
from dvnfc_cli.io.paths import why_unwritable

_CSS = """
body { font-family: -apple-system, "Segoe UI", Helvetica, Arial, sans-serif; margin: 2em auto;
       max-width: 1200px; color: #222; line-height: 1.4; padding: 0 1em; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; }
h2 { font-size: 1.2em; margin-top: 1.6em; border-bottom: 1px solid #ddd; padding-bottom: 0.2em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.92em; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.7em; text-align: left; }
th { background: #f3f3f3; }
td.num { text-align: right; font-variant-numeric: tabular-nums; font-family: monospace; }
tr.fail td { background: #fde8e8; }
.verdict { display: inline-block; padding: 0.15em 0.7em; border-radius: 0.3em; color: #fff;
           font-weight: bold; }
.pass { background: #2e7d32; } .fail { background: #c62828; }
span.status-fail { color: #c62828; font-weight: bold; } span.status-pass { color: #2e7d32; }
figure { margin: 1em 0; } figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #555; }
.muted { color: #777; font-size: 0.9em; }
"""


def _e(value: object) -> str:
    return html.escape(str(value), quote=True)


def _fmt(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "nan" if not math.isfinite(value) else f"{value:.6g}"
    return str(value)


def _expect_bounds(expect: Mapping[str, float]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for key, bound in sorted(expect.items()):
        name, _, kind = key.rpartition("_")
        out.setdefault(name, []).append((">= " if kind == "min" else "<= ") + _fmt(float(bound)))
    return out


def _table(headers: Sequence[str], rows: Sequence[tuple[Sequence[str], bool]], *, table_id: str) -> str:
    """rows: (cells already escaped, failed?) -> <table>."""
    head = "".join(f"<th>{_e(h)}</th>" for h in headers)
    body = []
    for cells, failed in rows:
        cls = ' class="fail"' if failed else ""
        body.append(f"<tr{cls}>" + "".join(cells) + "</tr>")
    return (
        f'<table id="{table_id}"><thead><tr>{head}</tr></thead><tbody>' + "".join(body) + "</tbody></table>"
    )


def _num_cell(value: Any) -> str:
    return f'<td class="num">{_e(_fmt(value))}</td>'


def _scenario_section(sc: Scenario, result: Mapping[str, Any]) -> str:
    rows: list[tuple[str, str]] = [
        ("name", sc.name),
        ("description", " ".join(sc.description.split())),
        ("duration", f"{sc.duration_s:g} s"),
        ("seed", str(sc.seed)),
        ("camera", str(result.get("camera", "unknown"))),
        ("UAVs", ", ".join(f"{u.id} at {list(u.start_m)}" for u in sc.uavs)),
        ("controller", f"{sc.controller.variant.value}, standoff {sc.controller.standoff_m:g} m"),
        ("fusion", "on" if sc.fusion.enabled else "off"),
        ("worker path", f"{len(sc.human.path)} keyframes, uniform {sc.human.uniform}"),
    ]
    if sc.world.tower is not None:
        t = sc.world.tower
        rows.append(("tower", f"at {list(t.position_m)}, height {t.height_m:g} m"))
    rows.append(("obstacles", str(len(sc.world.obstacles))))
    if sc.faults:
        rows.append(("faults", "; ".join(_fault_text(f) for f in sc.faults)))
    if sc.expect:
        rows.append(("expect", ", ".join(f"{k}: {_fmt(v)}" for k, v in sorted(sc.expect.items()))))
    body = "".join(f"<tr><th>{_e(k)}</th><td>{_e(v)}</td></tr>" for k, v in rows)
    return f'<h2>Scenario</h2><table id="scenario">{body}</table>'


def _fault_text(fault: Any) -> str:
    kind = getattr(fault, "kind", "fault")
    parts = [str(getattr(kind, "value", kind))]
    for name in ("uav", "from_s", "to_s", "at_s", "sigma_m"):
        v = getattr(fault, name, None)
        if v is not None:
            parts.append(f"{name}={_fmt(v)}")
    return " ".join(parts)


def render_report(
    result: Mapping[str, Any],
    *,
    scenario: Scenario | None,
    plots: Sequence[tuple[str, Path]] = (),
) -> str:
    """The HTML text of a report for a `dvnfc score` result document."""
    passed = bool(result.get("pass", False))
    failures: list[Mapping[str, Any]] = list(result.get("failures", []))
    failed_names = {str(f.get("metric")) for f in failures}
    title = f"dvnfc score: {result.get('run', '')}"
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        '<meta name="viewport" content="width=device-width, initial-scale=1">',
        f"<title>{_e(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{_e(scenario.name if scenario is not None else 'trajectory')} "
        f'<span id="verdict" class="verdict {"pass" if passed else "fail"}">'
        f"{'PASS' if passed else 'FAIL'}</span></h1>",
        f'<p class="muted">run {_e(result.get("run", ""))} &middot; dvnfc {_e(__version__)}</p>',
    ]
    if scenario is not None:
        parts.append(_scenario_section(scenario, result))

    metrics: Mapping[str, Any] = result.get("metrics", {}) or {}
    if metrics:
        bounds = _expect_bounds(scenario.expect if scenario is not None else {})
        golden = result.get("golden") or {}
        golden_metrics: Mapping[str, Any] = golden.get("metrics", {}) or {}
        headers = ["metric", "value", "expect", "golden", "status"]
        rows = []
        for name in sorted(metrics):
            failed = name in failed_names
            has_bound = name in bounds or name in golden_metrics
            status = (
                '<span class="status-fail">FAIL</span>'
                if failed
                else ('<span class="status-pass">pass</span>' if has_bound else "-")
            )
            rows.append(
                (
                    [
                        f"<td>{_e(name)}</td>",
                        _num_cell(metrics[name]),
                        f"<td>{_e(', '.join(bounds.get(name, [])))}</td>",
                        _num_cell(golden_metrics[name]) if name in golden_metrics else "<td></td>",
                        f"<td>{status}</td>",
                    ],
                    failed,
                )
            )
        parts.append("<h2>Metrics</h2>")
        parts.append(_table(headers, rows, table_id="metrics"))

    if failures:
        rows = [
            (
                [
                    f"<td>{_e(f.get('check', 'expect'))}</td>",
                    f"<td>{_e(f.get('metric'))}</td>",
                    _num_cell(f.get("value")),
                    f"<td>{_e(f.get('bound'))}</td>",
                    _num_cell(f.get("excess")),
                ],
                True,
            )
            for f in failures
        ]
        parts.append("<h2>Failures</h2>")
        parts.append(_table(["check", "metric", "value", "bound", "excess"], rows, table_id="failures"))

    golden = result.get("golden")
    if golden:
        devs: Mapping[str, Mapping[str, Any]] = golden.get("trajectories", {}) or {}
        rows = []
        for name, dev in devs.items():
            failed = any(n.startswith(f"trajectory.{name}.") for n in failed_names)
            rows.append(
                (
                    [
                        f"<td>{_e(name)}</td>",
                        _num_cell(dev.get("rmse_m")),
                        _num_cell(dev.get("max_m")),
                        _num_cell(dev.get("missing")),
                        _num_cell(dev.get("samples")),
                    ],
                    failed,
                )
            )
        parts.append(f"<h2>Golden {_e(golden.get('dir', ''))}</h2>")
        if golden.get("scenario_changed"):
            diff = "; ".join(golden.get("scenario_diff") or [])
            parts.append(
                "<p>The resolved scenario differs from the one the golden was recorded with"
                + (f": {_e(diff)}" if diff else "")
                + ".</p>"
            )
        parts.append(
            _table(["trajectory", "RMSE (m)", "max (m)", "missing", "samples"], rows, table_id="golden")
        )

    per_uav: Mapping[str, Mapping[str, Any]] = result.get("per_uav", {}) or {}
    if per_uav:
        rows = [
            (
                [
                    f"<td>{_e(u)}</td>",
                    _num_cell(v.get("human_rmse_m")),
                    _num_cell(v.get("human_error_max_m")),
                    _num_cell(v.get("estimates")),
                ],
                False,
            )
            for u, v in per_uav.items()
        ]
        parts.append("<h2>Fused estimate per UAV</h2>")
        parts.append(_table(["UAV", "RMSE (m)", "max (m)", "estimates"], rows, table_id="per-uav"))

    ape = result.get("ape")
    if ape:
        against = result.get("against", {}) or {}
        keys = ("rmse", "mean", "median", "std", "min", "max", "sse", "n_matched")
        parts.append("<h2>Absolute pose error (translation, m)</h2>")
        parts.append(
            f'<p class="muted">estimate {_e(against.get("estimate", ""))} against reference '
            f"{_e(against.get('reference', ''))}, alignment {_e(against.get('align', 'none'))}</p>"
        )
        parts.append(_table(list(keys), [([_num_cell(ape.get(k)) for k in keys], False)], table_id="ape"))

    if plots:
        parts.append("<h2>Plots</h2>")
        for caption, png in plots:
            try:
                data = Path(png).read_bytes()
            except OSError as err:
                raise InputError(f"cannot read plot for the report: {err.strerror}", path=png) from err
            b64 = base64.b64encode(data).decode("ascii")
            parts.append(
                f'<figure><img alt="{_e(caption)}" src="data:image/png;base64,{b64}">'
                f"<figcaption>{_e(caption)}</figcaption></figure>"
            )
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_report(
    path: Path,
    result: Mapping[str, Any],
    *,
    scenario: Scenario | None,
    plots: Sequence[tuple[str, Path]] = (),
) -> Path:
    out = Path(path)
    text = render_report(result, scenario=scenario, plots=plots)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic.write_text(out, text)
    except OSError as err:
        raise InputError(f"cannot write the report: {why_unwritable(out, err)}", path=out) from err
    return out
