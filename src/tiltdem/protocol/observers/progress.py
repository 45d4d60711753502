"""Progress: a callback told where the run is (a display, a test's trip wire)."""

from __future__ import annotations

from typing import Any, Callable

from .base import Observer


class Progress(Observer):
    """Calls ``callback({"t": [s], "n", "stage", "step"})`` when the kernels are ready (stage
    ``"ready"``, n = the extraction a resumed run continues after) and every chunk."""

    def __init__(self, callback: Callable[[dict[str, Any]], None]):
        self.callback = callback

    def ready(self, exp) -> None:
        self._tell(exp, "ready", exp.resumed_after or 0)

    def chunk(self, exp, n: int, stage: str) -> None:
        self._tell(exp, stage, n)

    def _tell(self, exp, stage: str, n: int) -> None:
        sc = exp.scene
        self.callback({"t": sc.time, "n": n, "stage": stage, "step": sc.step})
