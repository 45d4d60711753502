"""Regime and critical values from the per-extraction table (docs/physics.md, "Protocol").

* r(n) = N_out(n) / N_in(n); r_m = max_n r(n).
* Avalanche: r(n) > threshold (0.8); n_c = the first such n. Instant if n_c = 0, triggered if n_c > 0,
  none if no interval passes the threshold (n_c is then None: "n_c -> N0" in the paper).
* Collapse onset n_s: the first extraction of the unbroken run of intervals with N_out > 0 that
  ends at n_c; z_c = z(n_s - 1), the last state before the pile started to go.
* Decision (the spec is silent): for an instant avalanche (n_s = 0) there is no interval before
  the onset, so z_c is z measured at the end of settling, before the shake (``z_settle``), if no
  sphere had left by then; if the pile was already going during settling, z_c is undefined (None).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

# r_m above which a run without avalanche has its largest migration named in the one-line report
# and the figures' titles: a slide of a fifth of the pile is worth a reader's eye
NOTABLE_MIGRATION = 0.2


@dataclass(frozen=True)
class Outcome:
    regime: str  # "none", "triggered" or "instant"
    r_m: float
    n_c: int | None
    n_s: int | None
    z_c: float | None


def migration_ratio(n_out: int, n_in: int) -> float:
    """r = N_out / N_in; 0 when nothing was inside."""
    return n_out / n_in if n_in > 0 else 0.0


def classify(n: Sequence[int], n_in: Sequence[int], n_out: Sequence[int], z_mean: Sequence[float],
             threshold: float = 0.8, z_settle: float | None = None) -> Outcome:
    """Regime, r_m, n_c, n_s, z_c from the table rows (n must start at 0 and be consecutive)."""
    r = [migration_ratio(o, i) for o, i in zip(n_out, n_in)]
    r_m = max(r) if r else 0.0
    hits = [k for k, rk in enumerate(r) if rk > threshold]
    if not hits:
        return Outcome("none", r_m, None, None, None)
    k_c = hits[0]
    k_s = k_c
    while k_s > 0 and n_out[k_s - 1] > 0:
        k_s -= 1
    n_c, n_s = int(n[k_c]), int(n[k_s])
    if k_s > 0:
        z_c = float(z_mean[k_s - 1])
    else:
        z_c = None if z_settle is None else float(z_settle)
    return Outcome("instant" if n_c == 0 else "triggered", r_m, n_c, n_s, z_c)
