"""``run.log``: what happened in a run, in words, one line per event.

The header (version, config), the time of each stage, one line per extraction, checkpoints,
warnings, resumes and the ending. Each line starts with the wall-clock time and the simulated time
[s]; lines are appended and flushed at once, so the log survives a kill. A resumed run appends to
the same file.
"""

from __future__ import annotations

import datetime
from pathlib import Path


class RunLog:
    """Append-only ``run.log`` in ``folder``."""

    NAME = "run.log"

    def __init__(self, folder: str | Path, append: bool = False):
        self.path = Path(folder) / self.NAME
        self._file = self.path.open("a" if append else "w", encoding="utf-8")

    def write(self, text: str, t: float | None = None) -> None:
        """One line: wall-clock time, simulated time ``t`` [s] (if given), ``text``."""
        stamp = datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M:%S")
        sim = f"t = {t:9.3f} s" if t is not None else " " * 15
        for k, line in enumerate(text.splitlines() or [""]):
            self._file.write(f"{stamp}  {sim}  {line}\n" if k == 0 else f"{' ' * len(stamp)}  {' ' * 15}  {line}\n")
        self._file.flush()

    def append(self, lines: str) -> None:
        """Lines as they are (already stamped: another run's log), flushed at once."""
        self._file.write(lines if not lines or lines.endswith("\n") else lines + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()
