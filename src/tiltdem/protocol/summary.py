"""A run's summary (``summary.json``) and its one-line report.

Fields (README, "Running"): the config's main numbers, the outcome (z0, n_c, z_c, r_m and where it
happened, regime, stopped_by), the run's size and times, status and error, bookkeeping, the config.
"""

from __future__ import annotations

import math
from typing import Any

from .. import __version__
from ..measure.regime import NOTABLE_MIGRATION, classify
from ..numerics import engine_fingerprint
from .stages import Protocol


def summarize(p: Protocol, status: str, error: str | None, times: dict[str, Any]) -> dict[str, Any]:
    """The summary of the protocol ``p`` as it stands, ended with ``status`` (completed, interrupted,
    failed) and ``error``; ``times``: wall_time and compile_time [s], resumes. The observers' own
    fields (checkpoints, checkpoint_time: ``Observer.summary_fields``) start at nothing done."""
    cfg = p.cfg
    rows = p.rows
    out = classify([r["n"] for r in rows], [r["N_in"] for r in rows], [r["N_out"] for r in rows],
                   [r["z_mean"] for r in rows], cfg.avalanche_threshold,
                   p.z_settle if p.n_out_settle == 0 else None) if rows else None
    stopped_by = p.stopped_by if status == "completed" else status
    regime = out.regime if out else None
    if regime == "none" and stopped_by != "empty":
        regime = None  # undecided: spheres were left and none of the intervals so far was an avalanche
    k_m = max(range(len(rows)), key=lambda k: rows[k]["r"]) if rows else None  # the first largest r
    return {
        "N0": cfg.n0, "theta": cfg.theta, "scale": cfg.scale, "mu": cfg.mu, "fence_height": cfg.fence_height,
        "kn": cfg.kn, "dt": cfg.dt, "seed": cfg.seed,
        "z0": rows[0]["z_mean"] if rows else None,
        "n_c": out.n_c if out else None, "z_c": out.z_c if out else None,
        "r_m": out.r_m if out else None,
        "n_at_r_m": rows[k_m]["n"] if k_m is not None else None,
        "N_out_at_r_m": rows[k_m]["N_out"] if k_m is not None else None,
        "regime": regime, "stopped_by": stopped_by,
        "n_extractions": rows[-1]["n"] if rows else 0,
        "steps": p.scene.step, "sim_time": round(p.scene.time, 9),
        "wall_time": times["wall_time"], "compile_time": times["compile_time"], "version": __version__,
        "engine": engine_fingerprint(),
        "n_s": out.n_s if out else None, "z_settle": p.z_settle,
        "N_out0": rows[0]["N_out"] if rows else None,
        "status": status, "error": error, "config_hash": cfg.config_hash(),
        "neighbour_rebuilds": p.scene.neighbour_rebuilds,
        "protocol": cfg.protocol_label(), "resumes": times["resumes"],
        "checkpoints": 0, "checkpoint_time": 0.0,
        "config": cfg.model_dump(mode="json"),
    }


def outcome_line(s: dict[str, Any]) -> str:
    """The one-line report of a run summary: regime (or why it is undecided), n_c, z_c, the largest
    migration, times."""
    def f3(x) -> str:
        return "-" if x is None or not math.isfinite(x) else f"{x:.3f}"

    if s.get("regime") is None:
        why = {"max_extractions": "stopped by max_extractions", "order_exhausted": "extraction_order used up",
               "interrupted": "interrupted", "failed": "failed"}.get(s.get("stopped_by"), "not finished")
        head = f"regime = undecided ({why} after {s['n_extractions']} extractions, no avalanche so far)"
    else:
        head = f"regime = {s['regime']}, n_c = {'none' if s['n_c'] is None else s['n_c']}, " \
               f"n_s = {'-' if s['n_s'] is None else s['n_s']}"
    largest = ""
    if s.get("regime") not in ("triggered", "instant") and (s.get("r_m") or 0.0) > NOTABLE_MIGRATION:
        largest = f" (largest migration: {s['N_out_at_r_m']} spheres left after extraction {s['n_at_r_m']})"
    return (f"{head}, z0 = {f3(s['z0'])}, z_c = {f3(s['z_c'])}, r_m = {f3(s['r_m'])}{largest}, "
            f"extractions = {s['n_extractions']}, sim time = {s['sim_time']:.1f} s, wall time = {s['wall_time']:.1f} s"
            + (f" (+ {s['compile_time']:.1f} s kernels)" if s.get("compile_time", 0) >= 5 else ""))
