"""Colours of the simulated world that scenarios name: the worker's uniform and distractors.

Kept apart from the MuJoCo world so that scenario validation can check names without MuJoCo.
"""

from __future__ import annotations

import re

from dvnfc_cli.errors import ScenarioError

_HEX = re.compile(r"#[0-9a-f]{6}")

UNIFORM_RGB: dict[str, tuple[float, float, float]] = {
    "orange": (1.0, 0.45, 0.05),
    "blue": (0.1, 0.25, 0.8),
    "gray": (0.5, 0.5, 0.52),
}
"""Uniform colours of the worker (linear RGB in [0, 1])."""

NAMED_RGB: dict[str, tuple[float, float, float]] = {
    **UNIFORM_RGB,
    "grey": UNIFORM_RGB["gray"],
    "red": (0.85, 0.08, 0.06),
    "yellow": (1.0, 0.85, 0.1),
    "green": (0.1, 0.6, 0.15),
    "white": (0.95, 0.95, 0.95),
    "black": (0.08, 0.08, 0.08),
    "brown": (0.45, 0.3, 0.15),
}
"""Distractor colours: these names, or '#rrggbb'."""


def color_rgb(name: str, *, field: str) -> tuple[float, float, float]:
    """A colour name of NAMED_RGB or '#rrggbb' as linear RGB in [0, 1]; ScenarioError otherwise."""
    key = name.strip().lower()
    if key in NAMED_RGB:
        return NAMED_RGB[key]
    if _HEX.fullmatch(key):
        return (int(key[1:3], 16) / 255.0, int(key[3:5], 16) / 255.0, int(key[5:7], 16) / 255.0)
    raise ScenarioError(f"unknown colour {name!r} (use {', '.join(NAMED_RGB)} or #rrggbb)", field=field)
