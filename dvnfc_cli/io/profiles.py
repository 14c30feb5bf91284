"""Colour profiles for the detector: a built-in name or a YAML file of HSV ranges.

File format (OpenCV HSV: H in [0, 180), S and V in [0, 255]; `h: [lo, hi]` with lo > hi wraps
around red, e.g. `[170, 8]` is 170..179 and 0..8):

```yaml
name: red_vest            # optional
description: free text    # optional
ranges:
  - {h: [170, 8], s: [120, 255], v: [80, 255]}
  - {h: [9, 20], s: [160, 255], v: [100, 255]}
```
Errors name the file and the field: `profile custom.yaml: ranges[0].h: expected two integers in [0, 180)`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from dvnfc_cli.config import HsvRange
from dvnfc_cli.core.detector import PROFILES
from dvnfc_cli.errors import InputError
from dvnfc_cli.io import text_files
from dvnfc_cli.io.yaml_text import load_yaml, yaml_error_text

_TOP_KEYS = frozenset({"name", "description", "ranges"})
_RANGE_KEYS = ("h", "s", "v")
_LIMITS = {"h": (0, 179, "[0, 180)"), "s": (0, 255, "[0, 255]"), "v": (0, 255, "[0, 255]")}


def load_profile(name_or_path: str | Path) -> tuple[HsvRange, ...]:
    """HSV ranges of a built-in profile (orange, blue, gray, red) or of a YAML profile file."""
    text = str(name_or_path)
    key = text.strip().lower()
    if key in PROFILES:
        return PROFILES[key]
    if not key:  # Path("") is the current directory
        raise InputError(
            f"empty profile name: expected one of {', '.join(PROFILES)} or a YAML file of HSV ranges"
        )
    path = Path(text)
    if not path.is_file():
        if path.is_dir():
            raise InputError(f"profile {text}: is a directory, not a profile file")
        if path.exists():
            raise InputError(f"profile {text}: is not a regular file (a device or a pipe)")
        looks_like_file = path.suffix.lower() in (".yaml", ".yml") or len(path.parts) > 1
        if looks_like_file:
            raise InputError(f"profile {text}: no such file")
        raise InputError(
            f"unknown profile {text!r}: expected one of {', '.join(PROFILES)} or a YAML file of HSV ranges"
        )
    try:
        raw = text_files.read_text(path, max_bytes=text_files.MAX_CONFIG_BYTES)
    except OSError as err:
        raise InputError(f"profile {text}: cannot read: {err.strerror or err}") from err
    except UnicodeDecodeError as err:
        raise InputError(f"profile {text}: {text_files.not_text(err)}") from err
    try:
        doc = load_yaml(raw)
    except yaml.YAMLError as err:
        raise InputError(f"profile {text}: {yaml_error_text(err, 'not valid YAML')}") from err
    return parse_profile(doc, source=text)


def parse_profile(doc: Any, *, source: str = "<profile>") -> tuple[HsvRange, ...]:
    """Validate a loaded profile document into HSV ranges; InputError naming source and field."""

    def fail(field: str, message: str) -> InputError:
        return InputError(
            f"profile {source}: {field}: {message}" if field else f"profile {source}: {message}"
        )

    if not isinstance(doc, dict):
        raise fail("", "expected a mapping with a `ranges` list")
    unknown = sorted(str(k) for k in doc if k not in _TOP_KEYS)
    if unknown:
        raise fail(unknown[0], f"unknown key (allowed: {', '.join(sorted(_TOP_KEYS))})")
    for key in ("name", "description"):
        if key in doc and not isinstance(doc[key], str):
            raise fail(key, "expected a string")
    ranges = doc.get("ranges")
    if not isinstance(ranges, list) or not ranges:
        raise fail("ranges", "expected a non-empty list of {h: [lo, hi], s: [lo, hi], v: [lo, hi]}")
    out: list[HsvRange] = []
    for i, item in enumerate(ranges):
        where = f"ranges[{i}]"
        if not isinstance(item, dict):
            raise fail(where, "expected a mapping {h: [lo, hi], s: [lo, hi], v: [lo, hi]}")
        unknown = sorted(str(k) for k in item if k not in _RANGE_KEYS)
        if unknown:
            raise fail(f"{where}.{unknown[0]}", "unknown key (allowed: h, s, v)")
        bounds: dict[str, tuple[int, int]] = {}
        for ch in _RANGE_KEYS:
            lo_lim, hi_lim, shown = _LIMITS[ch]
            if ch not in item:
                raise fail(f"{where}.{ch}", "missing")
            pair = item[ch]
            ok = (
                isinstance(pair, list)
                and len(pair) == 2
                and all(
                    isinstance(x, int) and not isinstance(x, bool) and lo_lim <= x <= hi_lim for x in pair
                )
            )
            if not ok:
                raise fail(f"{where}.{ch}", f"expected two integers in {shown}, got {pair!r}")
            lo, hi = int(pair[0]), int(pair[1])
            if ch != "h" and lo > hi:
                raise fail(f"{where}.{ch}", f"lower bound {lo} is above upper bound {hi}")
            bounds[ch] = (lo, hi)
        out.append(
            HsvRange(
                h_min=bounds["h"][0],
                h_max=bounds["h"][1],
                s_min=bounds["s"][0],
                s_max=bounds["s"][1],
                v_min=bounds["v"][0],
                v_max=bounds["v"][1],
            )
        )
    return tuple(out)
