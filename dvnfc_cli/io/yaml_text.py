"""The YAML every file dvnfc reads is parsed with (scenarios, detector profiles, topic maps,
golden tolerances), and one line for its errors (rosbag2 metadata too).

`DvnfcLoader` is PyYAML's safe loader with two changes: numbers as YAML 1.2 reads them (`1e-6`
is a float, not the string PyYAML's YAML 1.1 makes of it; `010` is ten) and a duplicate key is an
error (the last one silently winning would, in a tolerance file, loosen a regression check
without anyone noticing).
"""

from __future__ import annotations

import re
from typing import Any

import yaml


class TooDeepError(yaml.YAMLError):
    """Collections nested deeper than PyYAML's recursive parser can follow."""


def load_yaml(text: str) -> Any:
    """`text` parsed with `DvnfcLoader`; yaml.YAMLError (see `yaml_error_text`) if it is not valid,
    also for lists or mappings nested hundreds deep (PyYAML recurses once per level: that was a
    RecursionError and thousands of traceback lines)."""
    try:
        return yaml.load(text, Loader=DvnfcLoader)
    except RecursionError:
        raise TooDeepError("lists or mappings nested too deeply to read") from None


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


class DvnfcLoader(yaml.SafeLoader):
    """`yaml.SafeLoader` with YAML 1.2 numbers (below) and duplicate-key errors."""

    def construct_mapping(self, node: yaml.MappingNode, deep: bool = False) -> dict[Any, Any]:
        seen: set[Any] = set()
        for key_node, _ in node.value:
            if key_node.tag == "tag:yaml.org,2002:merge":
                continue
            key = self.construct_object(key_node, deep=True)
            try:
                duplicate = key in seen
                seen.add(key)
            except TypeError:  # an unhashable key: the base constructor reports it
                continue
            if duplicate:
                raise yaml.constructor.ConstructorError(
                    "while constructing a mapping",
                    node.start_mark,
                    f"duplicate key {key!r}",
                    key_node.start_mark,
                )
        return super().construct_mapping(node, deep=deep)


_INT_TAG = "tag:yaml.org,2002:int"
_FLOAT_TAG = "tag:yaml.org,2002:float"
# numbers as YAML 1.2's core schema reads them: no YAML 1.1 octal (`010` is ten) or base-60
# (`1:30` is text), exponents without a dot (`1e-6`); booleans stay YAML 1.1 (`yes`, `on`)
DvnfcLoader.yaml_implicit_resolvers = {
    first: [(tag, rx) for tag, rx in resolvers if tag not in (_INT_TAG, _FLOAT_TAG)]
    for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
DvnfcLoader.add_implicit_resolver(
    _INT_TAG, re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$"), list("-+0123456789")
)
DvnfcLoader.add_implicit_resolver(
    _FLOAT_TAG,
    re.compile(
        r"^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"
    ),
    list("-+0123456789."),
)


def _construct_int(loader: yaml.SafeLoader, node: yaml.ScalarNode) -> int:
    text = str(loader.construct_scalar(node))
    if text.startswith("0o"):
        return int(text[2:], 8)
    if text.startswith("0x"):
        return int(text[2:], 16)
    return int(text, 10)


DvnfcLoader.add_constructor(_INT_TAG, _construct_int)
