"""One line for a YAML syntax error, the same in every file dvnfc reads (scenarios, profiles,
topic maps, rosbag2 metadata, golden tolerances)."""

from __future__ import annotations

import yaml


def yaml_error_text(err: yaml.YAMLError, lead: str = "invalid YAML") -> str:
    """`invalid YAML at line 12, column 5: duplicate key 'seed'`, or `invalid YAML: <the
    error's first line>` when PyYAML gives no position."""
    if isinstance(err, yaml.MarkedYAMLError):
        what = err.problem or err.context or type(err).__name__
        mark = err.problem_mark or err.context_mark
        if mark is not None:
            return f"{lead} at line {mark.line + 1}, column {mark.column + 1}: {what}"
        return f"{lead}: {what}"
    return f"{lead}: {str(err).splitlines()[0] if str(err) else type(err).__name__}"
