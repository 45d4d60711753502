"""The progress bar of one run in a terminal (used by ``tiltdem run``).

A display must never fail a run: every call is guarded, and a bar that raises switches itself off
with one line on stderr. What it shows:

* before the first step: "compiling kernels (first run only)" or "loading kernels";
* then the stage and extraction n, the simulated time, steps/s and an ETA, both measured from the
  moment the kernels were ready (so neither counts the compilation, and both restart after
  ``--resume``);
* the percentage of the expected simulated time: the stages plus n_est extractions, with n_est
  from ``max_extractions`` or else the model's n_c (eq. 6, the paper's z_0 and z_c), raised when the
  run goes past it; an interval lasts ``interval`` (fixed) or, adaptive, the mean of the intervals so
  far. The percentage never goes backwards and reaches 100 % only when the run has ended.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO

from .model import paper_n_c


def _clock(seconds: float) -> str:
    seconds = int(round(max(seconds, 0.0)))
    h, rest = divmod(seconds, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class RunProgress:
    """A tqdm bar over one run of ``cfg``; call it with the run's progress dicts."""

    def __init__(self, cfg, cached: bool | None, file: TextIO | None = None, clock=time.perf_counter):
        self.cfg = cfg
        self.clock = clock  # wall clock [s]
        self.file = file if file is not None else sys.stderr
        self.t_stages = cfg.stage_time
        self.model_n_c = paper_n_c(cfg.n0)
        self.fraction = 0.0
        self.ready: tuple[float, float, int] | None = None  # (wall, t, step) when the kernels were ready
        self.bar = None
        self._guard(self._open, {True: "loading kernels", False: "compiling kernels (first run only, ~30-60 s)",
                                 None: "loading or compiling kernels (~30-60 s if compiling)"}[cached])

    # -------------------------------------------------------------- never raises
    def __call__(self, info: dict[str, Any]) -> None:
        self._guard(self._update, info)

    def close(self, finished: bool) -> None:
        """End the bar: at 100 % if the run ``finished``, else where it stood (Ctrl-C, an error)."""
        self._guard(self._close, finished)

    def _guard(self, method, *args) -> None:
        if self.bar is False:  # switched off after an error
            return
        try:
            method(*args)
        except Exception as exc:  # noqa: BLE001 - a display must never stop a run
            try:
                if self.bar:
                    self.bar.close()
            except Exception:  # noqa: BLE001
                pass
            self.bar = False
            print(f"tiltdem: progress display switched off ({type(exc).__name__}: {exc}); the run goes on",
                  file=self.file)

    # -------------------------------------------------------------- the bar
    def _open(self, text: str) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=1000, file=self.file, dynamic_ncols=True, mininterval=0.5, bar_format=self._format(""))
        self.bar.set_description_str(text, refresh=True)

    @staticmethod
    def _format(text: str) -> str:
        """tqdm's bar format with ``text`` after the bar (tqdm's own postfix would start with a comma)."""
        return "{desc} {percentage:3.0f}%|{bar}| " + text.replace("{", "{{").replace("}", "}}")

    def n_est(self, n: int) -> int:
        """The extractions the run is expected to make, seen during extraction n."""
        if self.cfg.max_extractions is not None:
            return self.cfg.max_extractions
        if not self.cfg.stop_after_avalanche:  # goes on until the box is empty
            return max(self.cfg.n0, n + 1)
        return max(self.model_n_c, n + max(1, n // 10))

    def expected_time(self, t: float, n: int) -> float:
        """Expected simulated time of the whole run [s], seen at time t during extraction n."""
        cfg = self.cfg
        n_est = self.n_est(n)
        if not cfg.adaptive_interval:
            per = cfg.interval
        elif n >= 2:
            per = max(cfg.rest_min_time, (t - self.t_stages) / (n - 1))
        else:
            per = max(cfg.rest_min_time, t - self.t_stages) if n == 1 else cfg.rest_min_time
        return self.t_stages + n_est * per

    def _update(self, info: dict[str, Any]) -> None:
        t, n, step = float(info["t"]), int(info["n"]), int(info["step"])
        now = self.clock()
        if self.ready is None or info["stage"] == "ready":
            self.ready = (now, t, step)
        total = self.expected_time(t, n)
        self.fraction = min(0.999, max(self.fraction, t / total if total > 0 else 0.0))
        wall, t0, step0 = self.ready
        spent = now - wall
        parts = [f"t = {t:.1f} s sim"]
        if spent > 0.5 and step > step0:
            parts.append(f"{(step - step0) / spent:,.0f} steps/s")
            if t > t0:
                remaining = (total - t) / ((t - t0) / spent)
                parts.append(f"ETA {_clock(remaining)}")
                if self.cfg.max_extractions is None and self.cfg.stop_after_avalanche:
                    parts[-1] += f" if n_c ~ {self.n_est(n)}"
        stage = "starting" if info["stage"] == "ready" else info["stage"]
        self.bar.set_description_str(f"{stage:>7} n={n}", refresh=False)
        self.bar.bar_format = self._format(", ".join(parts))
        self.bar.update(int(round(1000 * self.fraction)) - self.bar.n)

    def _close(self, finished: bool) -> None:
        if self.bar is None:
            return
        if finished:
            self.bar.update(1000 - self.bar.n)
        else:
            self.bar.refresh()
        self.bar.close()

