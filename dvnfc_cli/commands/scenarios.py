"""`dvnfc scenarios list | validate FILE...`: library functions behind the thin CLI.

`list_corpus()` returns plain data (its `--json` document; `format_corpus` renders it for a
terminal), `validate_files()` a `FileCheck` per file (`validation_to_json` makes its document; the
CLI writes `ok PATH` on stdout, errors and `FileCheck.warnings()` on stderr, and exits 2 when any
file fails).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from dvnfc_cli.errors import ScenarioError
from dvnfc_cli.scenario import list_scenarios, load_scenario, resolve_scenario
from dvnfc_cli.scenario_advice import Advice, advise


def list_corpus(dirs: Sequence[Path | str] | None = None) -> list[dict[str, object]]:
    """One entry per scenario file of the corpus (./scenarios, then the packaged scenarios):
    `{"name", "path", "description", "valid", "error"}` (`error` is the one-line message or None)."""
    rows: list[dict[str, object]] = []
    for info in list_scenarios(dirs):
        error: str | None = None
        try:
            load_scenario(info.path)
        except ScenarioError as err:
            error = str(err)
        rows.append(
            {
                "name": info.name,
                "path": str(info.path),
                "description": info.description,
                "valid": error is None,
                "error": error,
            }
        )
    names = [str(r["name"]) for r in rows]
    runs: dict[str, str | None] = {}  # a name that several files declare: the file it runs
    for name in {n for n in names if names.count(n) > 1}:
        try:
            runs[name] = str(resolve_scenario(name, dirs=dirs))
        except ScenarioError:
            runs[name] = None
    for row in rows:
        if row["name"] in runs:
            row["runs_as_name"] = runs[str(row["name"])] == row["path"]
            row["name_runs"] = runs[str(row["name"])]  # the file `dvnfc simulate NAME` runs
    return rows


@dataclass(frozen=True)
class FileCheck:
    """One file's validation: its error, or the advice on the valid scenario (`scenario_advice`)."""

    path: Path
    error: ScenarioError | None
    advice: tuple[Advice, ...] = ()

    def warnings(self) -> list[str]:
        """The advice as lines naming the file and field."""
        return [a.line(str(self.path)) for a in self.advice]


def validate_files(paths: Sequence[Path | str], *, overrides: Sequence[str] = ()) -> list[FileCheck]:
    """Validate each file (or bare corpus name)."""
    results: list[FileCheck] = []
    for arg in paths:
        try:
            path = resolve_scenario(str(arg))
        except ScenarioError as err:
            results.append(FileCheck(Path(arg), err))
            continue
        try:
            sc = load_scenario(path, overrides)
        except ScenarioError as err:
            results.append(FileCheck(path, err))
        else:
            results.append(FileCheck(path, None, advise(sc)))
    return results


def validation_to_json(results: Sequence[FileCheck]) -> list[dict[str, object]]:
    """`[{"path", "valid", "field", "error", "warnings"}]` for `--json`."""
    return [
        {
            "path": str(r.path),
            "valid": r.error is None,
            "field": None if r.error is None else r.error.field or None,
            "error": None if r.error is None else str(r.error),
            "warnings": r.warnings(),
        }
        for r in results
    ]


def format_corpus(rows: Sequence[dict[str, object]]) -> str:
    """A table: name, path, description; invalid files are marked and followed by their error."""
    if not rows:
        return "no scenarios found (looked in ./scenarios and the packaged corpus)"
    width = max(len(str(r["name"])) for r in rows)
    lines = []
    for r in rows:
        mark = "" if r["valid"] else "  [INVALID]"
        lines.append(f"{r['name']!s:<{width}}  {r['path']}{mark}")
        if r["description"]:
            lines.append(f"{'':<{width}}  {r['description']}")
        if r["error"]:
            lines.append(f"{'':<{width}}  {r['error']}")
        if r.get("runs_as_name") is False:
            runs = r.get("name_runs")
            which = f"runs {runs}" if runs else "names no one file"
            lines.append(
                f"{'':<{width}}  note: several files declare this name and `{r['name']}` {which}; "
                "give this one by its path"
            )
    return "\n".join(lines)
