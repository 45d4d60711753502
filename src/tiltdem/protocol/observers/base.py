"""What an observer is: the hooks (its triggers) and a periodic trigger over extraction numbers.

As HOOMD-blue's writers, each observer decides by its trigger when it acts and keeps its own state;
here the triggers are the run's events, one hook each, and an observer overrides those it needs:

* ``open(exp)``: before the kernels are compiled; ``exp.files`` is the run folder open for writing
  (``storage.output.RunWriter``), or None for a run without one;
* ``ready(exp)``: the kernels are ready, the first step comes next;
* ``chunk(exp, n, stage)``: every ``exp.protocol.cadence.chunk`` steps (``frame_interval``, on the
  trace's grid) of a stage (settle, shake, rest, extract) during the interval of extraction n;
* ``stage_end(exp, n, stage)``: after each stage and each extraction's interval;
* ``row(exp, row, fields)``: after each measurement, ``row`` as in ``storage.output.COLUMNS``
  (n = 0: the initial state; ``exp.rows`` holds it already) and ``fields`` = (z_i, E_i [J]) by id;
* ``after_row(exp, n)``: once every observer has taken extraction n's row: a consistent point, where
  a checkpoint is taken (so that it holds every observer's state after that row);
* ``note(exp, text)``: a line for the run log (``Experiment.log``);
* ``finish(exp)``: the run ends (completed, interrupted or failed), its folder still open: write
  what is held;
* ``end(exp, summary)``: at the end, completed, interrupted or failed (``summary["status"]``).

For exact restarts an observer with state gives ``checkpoint()`` (entries of the checkpoint's meta:
JSON values, or lists of state dicts of arrays under ``recent`` and ``frames``) and takes them back
in ``restore(meta)``; ``summary_fields()`` are fields it sets in the summary.
"""

from __future__ import annotations

from typing import Any


class Observer:
    """Records something of a run; every hook does nothing until overridden."""

    def open(self, exp) -> None:
        pass

    def ready(self, exp) -> None:
        pass

    def chunk(self, exp, n: int, stage: str) -> None:
        pass

    def stage_end(self, exp, n: int, stage: str) -> None:
        pass

    def row(self, exp, row: dict[str, Any], fields: tuple) -> None:
        pass

    def after_row(self, exp, n: int) -> None:
        pass

    def note(self, exp, text: str) -> None:
        pass

    def finish(self, exp) -> None:
        pass

    def end(self, exp, summary: dict[str, Any]) -> None:
        pass

    def checkpoint(self) -> dict[str, Any]:
        return {}

    def restore(self, meta: dict[str, Any]) -> None:
        pass

    def summary_fields(self) -> dict[str, Any]:
        return {}


class Periodic:
    """True for extraction numbers n = 0, every, 2 every, ... (HOOMD's ``Periodic``); never for every = 0."""

    def __init__(self, every: int):
        self.every = int(every)

    def __call__(self, n: int) -> bool:
        return self.every > 0 and n % self.every == 0
