"""The sweep's jobs: `--seeds` and `--grid` parsing, the scenario x configuration x seed product,
each job's resolved scenario (validated before anything runs), its key and its run directory.

A job's *key* is the sha256 of the resolved scenario (`scenario_to_dict` after every override,
the seed and the duration included) plus the camera mode and the duration; a finished run stores
it in its `job.json`, which is how a re-run of the same sweep recognises it. A *configuration* is
everything but the seed: its hash (12 hex digits) names the directory that holds its seeds,
`DIR/runs/<scenario>/<config-hash>/seed-<n>`.
"""

from __future__ import annotations

import collections
import hashlib
import itertools
import json
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dvnfc_cli.config import Scenario
from dvnfc_cli.errors import InputError, ScenarioError
from dvnfc_cli.scenario import (
    FROM_SET,
    dump_scenario_yaml,
    load_scenario,
    override_key,
    parse_override,
    resolve_scenario,
    scenario_to_dict,
    with_override_origins,
)
from dvnfc_cli.scenario_advice import Advice, advise

__all__ = [
    "GridAxis",
    "JobSpec",
    "SweepJob",
    "build_jobs",
    "check_set_against_options",
    "config_hash",
    "format_value",
    "job_key",
    "parse_grid",
    "parse_seeds",
    "split_values",
]

_SEEDS_ITEM_RE = re.compile(r"\s*(\d+)\s*(?::\s*(\d+)\s*)?")


@dataclass(frozen=True)
class GridAxis:
    """One `--grid key=v1,v2,...`: the key path as typed and the value texts (YAML, one each)."""

    key: str
    values: tuple[str, ...]


@dataclass(frozen=True)
class JobSpec:
    """What a worker needs to run one job: plain, picklable data (no paths of the driver's corpus)."""

    key: str
    scenario_yaml: str
    """The configuration's fully resolved scenario (workers need dvnfc, not the scenario files)."""
    seed: int
    """The job's seed, applied on top of `scenario_yaml`."""
    run_dir: str
    """Absolute path of the job's run directory."""
    camera: str
    images: str
    timeout_s: float | None
    meta: dict[str, Any]
    """Stored in the run's job.json (scenario, source, seed, config, grid values)."""


@dataclass(frozen=True)
class SweepJob:
    scenario: str
    """The scenario's `name`."""
    config: str
    """Hash of the configuration (everything but the seed)."""
    config_index: int
    """Position of the configuration in the grid product (the row order of the CSVs)."""
    seed: int
    grid: tuple[tuple[str, Any], ...]
    """(key path, resolved value) per --grid axis, in the order given."""
    rel_dir: str
    """The run directory relative to the sweep's --out (`runs/<scenario>/<config>/seed-<n>`)."""
    spec: JobSpec
    advice: tuple[Advice, ...] = ()
    """What `scenario_advice` says of the configuration's resolved scenario (the same for
    every seed)."""

    @property
    def key(self) -> str:
        return self.spec.key


MAX_SEEDS = 100_000
"""Seeds of one --seeds (a sweep of them runs for days already): a range past it is refused
before its list is made (`0:99999999999` took all memory)."""


def parse_seeds(text: str) -> tuple[int, ...]:
    """`"0:50"` -> 0..49 (half-open), `"3"` -> (3,), `"0:3,10"` -> (0, 1, 2, 10)."""
    seeds: list[int] = []
    for item in text.split(","):
        m = _SEEDS_ITEM_RE.fullmatch(item)
        if m is None and item.strip().startswith("-"):
            raise InputError(f"--seeds: seeds are integers >= 0, got {item.strip()!r}")
        if m is None:
            raise InputError(
                f"--seeds: expected A:B (the half-open range A..B-1) or N, or a comma list of them, "
                f"got {text!r}"
            )
        lo = int(m.group(1))
        hi = lo + 1 if m.group(2) is None else int(m.group(2))
        if hi <= lo:
            raise InputError(
                f"--seeds: the range {item.strip()!r} is empty (A:B runs A..B-1, so B must be > A)"
            )
        if len(seeds) + hi - lo > MAX_SEEDS:  # before the list is made
            raise InputError(f"--seeds: more than {MAX_SEEDS} seeds in {text!r}")
        seeds.extend(range(lo, hi))
    dup = sorted(s for s, n in collections.Counter(seeds).items() if n > 1)
    if dup:
        raise InputError(f"--seeds: seed {dup[0]} is given twice in {text!r}")
    return tuple(seeds)


def split_values(text: str) -> list[str]:
    """Split `1e-5,1e-4` on the commas outside brackets, braces and quotes (`[1, 2, 0.2],[3, 4, 0.2]`)."""
    out: list[str] = []
    depth = 0
    quote = ""
    cur: list[str] = []
    for ch in text:
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append("".join(cur).strip())
            cur = []
            continue
        cur.append(ch)
    out.append("".join(cur).strip())
    return out


def parse_grid(items: Sequence[str], *, overrides: Sequence[str] = ()) -> tuple[GridAxis, ...]:
    """`["controller.lambda3=1e-5,1e-4"]` -> axes; one-line InputError on a malformed item."""
    axes: list[GridAxis] = []
    set_keys = {override_key(o) for o in overrides}
    for item in items:
        key, sep, rest = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise InputError(f"--grid expects key.path=v1,v2,..., got {item!r}")
        if key == "seed":
            raise InputError("--grid seed: use --seeds A:B for seeds")
        values = split_values(rest)
        if any(not v for v in values):
            raise InputError(f"--grid {key}: empty value in {rest!r} (expected v1,v2,...)")
        if len(set(values)) != len(values):
            raise InputError(f"--grid {key}: a value is given twice in {rest!r}")
        if any(a.key == key for a in axes):
            raise InputError(f"--grid {key}: the key is given twice; list all its values in one --grid")
        overlap = next((a.key for a in axes if _related(a.key, key)), None)
        if overlap is not None:  # one axis would silently undo the other in every run
            raise InputError(f"--grid {key}: --grid {overlap} sets it or a part of it; give it in one place")
        clash = next((k for k in sorted(set_keys) if _related(k, key)), None)
        if clash == key:
            raise InputError(f"--grid {key}: the key is also given with --set; give it in one place")
        if clash is not None:  # one of them would silently undo the other
            raise InputError(f"--grid {key}: --set {clash} sets it or a part of it; give it in one place")
        axes.append(GridAxis(key, tuple(values)))
    return tuple(axes)


def _digest(data: Any) -> str:
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def job_key(sc: Scenario, camera: str) -> str:
    """sha256 of the resolved scenario (seed and duration included) plus the camera mode and duration."""
    return _key_of_raw(scenario_to_dict(sc), camera)


def _key_of_raw(raw: dict[str, Any], camera: str) -> str:
    return _digest({"scenario": raw, "camera": camera, "duration_s": raw["duration_s"]})


def config_hash(sc: Scenario, camera: str) -> str:
    """12 hex digits naming a configuration: the resolved scenario without its seed, plus the camera."""
    data = scenario_to_dict(sc)
    data.pop("seed", None)
    return _digest({"scenario": data, "camera": camera})[:12]


def _value_at(data: Any, tokens: Sequence[str | int]) -> Any:
    for tok in tokens:
        if isinstance(tok, int):
            data = data[tok] if isinstance(data, list) and tok < len(data) else None
        else:
            data = data.get(tok) if isinstance(data, dict) else None
    return data


def format_value(value: Any) -> str:
    """A CSV cell: floats with repr, booleans true/false, null empty, lists and mappings as JSON."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int | str):
        return str(value)
    return json.dumps(value, sort_keys=True, separators=(", ", ": "))


def check_set_against_options(overrides: Sequence[str], *, seeds_given: bool, duration_given: bool) -> None:
    """InputError for a `--set` of what `--seeds` / `--duration` also give (sweep, compare): one
    of the two would be dropped without a word."""
    set_keys = {override_key(o) for o in overrides}
    if seeds_given and "seed" in set_keys:
        raise InputError("--set seed: the seed is swept with --seeds; give it in one place")
    if duration_given and "duration_s" in set_keys:
        raise InputError("--set duration_s: the duration is also given with --duration; give it in one place")


def _related(field: str, key: str) -> bool:
    """The error's field is the grid key, inside it, or the part of it that does not exist."""
    return any(a == b or a.startswith((b + ".", b + "[")) for a, b in ((field, key), (key, field)))


def _origin(override: str, grid_keys: Sequence[str]) -> str:
    """Which option an override of the sweep came from: `--grid KEY`, `--set KEY`, --duration, --seeds."""
    key = override_key(override)
    if key in grid_keys:
        return f"--grid {key}"
    return {"duration_s": "--duration", "seed": "--seeds"}.get(key, f"--set {key}")


def _load(path: Path, overrides: Sequence[str], grid_keys: Sequence[str], n_set: int) -> Scenario:
    """load_scenario, with errors on a --grid key said to come from --grid (not --set).

    `overrides` are the `--set` ones (the first `n_set`), then the grid's, --duration's and the
    seed's; an error in a field none of them set, made by them, names the options they came from."""
    try:
        return load_scenario(path, overrides)
    except ScenarioError as err:
        field = err.field
        reason = err.reason
        if field and any(_related(field, k) for k in grid_keys):
            reason = reason.replace(FROM_SET, "")
            raise ScenarioError(f"{reason} (from --grid)", file=err.file, field=field) from None
        origins = [
            f"--set {override_key(o)}" if i < n_set else _origin(o, grid_keys)
            for i, o in enumerate(overrides)
        ]
        named = with_override_origins(err, overrides, origins)
        if named is None:
            raise
        raise named from None


def build_jobs(
    scenarios: Sequence[str],
    *,
    seeds: Sequence[int] | None,
    grid: Sequence[GridAxis],
    overrides: Sequence[str],
    camera: str,
    images: str,
    duration_s: float | None,
    timeout_s: float | None,
    out_dir: Path,
) -> list[SweepJob]:
    """Every job of the sweep, in row order (scenario, configuration, seed), each scenario validated.

    Raises ScenarioError (exit 2) naming the file and field of the first job that does not validate,
    and InputError when two jobs would be the same run (a scenario given twice, equal grid values).
    """
    if not scenarios:
        raise InputError("sweep: give at least one SCENARIO")
    check_set_against_options(overrides, seeds_given=bool(seeds), duration_given=duration_s is not None)
    if duration_s is not None and any(a.key == "duration_s" for a in grid):
        raise InputError(
            "--grid duration_s: the duration is also given with --duration; give it in one place"
        )
    seeds = sorted(seeds) if seeds else seeds
    out_abs = out_dir.resolve()
    grid_keys = [a.key for a in grid]
    tail = [] if duration_s is None else [f"duration_s={duration_s!r}"]
    jobs: list[SweepJob] = []
    seen: dict[str, str] = {}
    for arg in scenarios:
        path = resolve_scenario(arg)
        combos = list(itertools.product(*[a.values for a in grid]))
        for index, combo in enumerate(combos):
            grid_over = [f"{a.key}={v}" for a, v in zip(grid, combo, strict=True)]
            first_seed = [] if not seeds else [f"seed={seeds[0]}"]
            base = _load(path, [*overrides, *grid_over, *tail, *first_seed], grid_keys, len(overrides))
            raw = scenario_to_dict(base)
            grid_values = tuple((a.key, _value_at(raw, parse_override(f"{a.key}=0")[0])) for a in grid)
            config = config_hash(base, camera)
            base_yaml = dump_scenario_yaml(base)
            label = " ".join(f"{a.key}={v}" for a, v in zip(grid, combo, strict=True))
            advice = advise(base)
            for seed in seeds or (base.seed,):
                # The seed is a top-level integer (validated >= 0 by parse_seeds): setting it in the
                # resolved data is what load_scenario(..., ["seed=N"]) gives, which the worker checks.
                key = _key_of_raw({**raw, "seed": seed}, camera)
                what = f"{arg} seed {seed}" + (f" {label}" if label else "")
                if key in seen:
                    raise InputError(
                        f"sweep: {seen[key]!r} and {what!r} are the same run "
                        "(a scenario given twice, or two grid values that resolve to the same scenario)"
                    )
                seen[key] = what
                rel = f"runs/{base.name}/{config}/seed-{seed}"
                meta = {
                    "scenario": base.name,
                    "source": str(path.resolve()),
                    "seed": seed,
                    "config": config,
                    "grid": {k: v for k, v in grid_values},
                    "overrides": [*overrides, *grid_over, *tail],
                    "camera": camera,
                    "images": images,
                    "duration_s": base.duration_s,
                }
                spec = JobSpec(
                    key=key,
                    scenario_yaml=base_yaml,
                    seed=seed,
                    run_dir=str(out_abs / rel),
                    camera=camera,
                    images=images,
                    timeout_s=timeout_s,
                    meta=meta,
                )
                jobs.append(SweepJob(base.name, config, index, seed, grid_values, rel, spec, advice))
    return jobs
