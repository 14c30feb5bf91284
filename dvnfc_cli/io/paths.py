"""Why an output file could not be written, said the way a user can act on it."""

from __future__ import annotations

from pathlib import Path


def why_unwritable(path: Path, err: OSError) -> str:
    """The reason writing `path` failed with `err`: a file standing where one of its directories
    should be (`x.png is a file, not a directory`), else the OS's own words."""
    blocker = next((p for p in Path(path).parents if p.exists() and not p.is_dir()), None)
    if blocker is not None:
        return f"{blocker} is a file, not a directory"
    return str(err.strerror or err)
