"""An extraction order read from a file: sphere ids one a line, or a run's ``extractions.csv``."""

from __future__ import annotations

import csv
from pathlib import Path

from ..errors import ConfigError


def read_extraction_order(path: str | Path) -> tuple[int, ...]:
    """Sphere ids from a file, one a line (blank lines and # comments allowed), or from a run's
    extractions.csv (its extracted_id column, less the initial row's -1); ConfigError if unreadable."""
    try:
        lines = Path(path).read_text().splitlines()
    except OSError as exc:
        raise ConfigError("extraction_order", f"cannot read {path}: {exc.strerror or exc}") from None
    if lines and "extracted_id" in lines[0].split(","):
        return _from_table(path, lines)
    ids = []
    for k, line in enumerate(lines, 1):
        text = line.split("#", 1)[0].strip()
        if not text:
            continue
        try:
            ids.append(int(text))
        except ValueError:
            raise ConfigError("extraction_order", f"{path}, line {k}: {text!r} is not a sphere id "
                                                  "(one integer a line)") from None
    if not ids:
        raise ConfigError("extraction_order", f"{path} holds no sphere id")
    return tuple(ids)


def _from_table(path: str | Path, lines: list[str]) -> tuple[int, ...]:
    """The extracted_id column of a run's extractions.csv, without the initial row's -1."""
    ids = []
    for k, row in enumerate(csv.DictReader(lines), 2):
        text = (row.get("extracted_id") or "").strip()
        try:
            i = int(text)
        except ValueError:
            raise ConfigError("extraction_order", f"{path}, line {k}: extracted_id {text!r} is not a sphere "
                                                  "id") from None
        if i >= 0:  # the initial row has -1
            ids.append(i)
    if not ids:
        raise ConfigError("extraction_order", f"{path} records no extraction")
    return tuple(ids)
