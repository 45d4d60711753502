"""The paper's statistical model of the extractions (paper eqs. 4-7; docs/physics.md).

Each extraction takes one sphere and, on average, two contacts from the spheres inside, so

* eq. 4, recursive:  z_n = z_{n-1} (1 - 2 / N_in(n)),  N_in(n) = N0 - n
* eq. 5, product:    z_n = z_0 prod_{i=1..n} (1 - 2 / (N0 - i))
* eq. 6, critical:   n_c = ln(z_c / z_0) / ln(1 - 2 / N0)        (small-i approximation)
* eq. 7, packing:    phi_c = phi_HE (1 - n_c / N0),  phi_HE = pi / (2 sqrt 3) = 0.9069

Estimates from a set of runs (``Estimate``) give mean, standard deviation and the min-max band,
as the paper's Fig. 6 does; ``n_c_band`` carries a band of z_c through eq. 6.

This module is the one home of these equations and of the paper's numbers (``PAPER_*``): progress
bars, time estimates and figures take them from here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import numpy as np

PHI_HE = math.pi / (2.0 * math.sqrt(3.0))  # packing fraction of the perfect hexagonal monolayer

# the paper's values (its text and figures; docs/physics.md)
PAPER_Z0 = 5.22
PAPER_ZC = 4.27
PAPER_ZC_MIN = 3.98
PAPER_ZC_MAX = 4.51
PAPER_LOWER_CRITICAL_ANGLE = 16.0  # [deg] no avalanche below it (Fig. 2b, mu = 0.7)


def _check_n0(n0: int) -> None:
    if not (isinstance(n0, (int, np.integer)) and n0 > 2):
        raise ValueError(f"n0 must be an integer > 2 (spheres at the start), got {n0!r}")


def z_mean_recursive(z0: float, n0: int, n: int, n_in: Sequence[int] | None = None) -> np.ndarray:
    """eq. 4: z_k for k = 0..n, applying z_k = z_{k-1} (1 - 2/N_in(k)); N_in(k) = N0 - k unless given."""
    _check_n0(n0)
    z = np.empty(n + 1)
    z[0] = z0
    for k in range(1, n + 1):
        n_in_k = (n0 - k) if n_in is None else n_in[k - 1]
        z[k] = z[k - 1] * (1.0 - 2.0 / n_in_k) if n_in_k > 2 else 0.0
    return z


def z_mean_model(z0: float, n0: int, n: int | np.ndarray) -> np.ndarray:
    """eq. 5: z_n = z_0 prod_{i=1..n} (1 - 2/(N0 - i)), for an integer or an array of n (>= 0)."""
    _check_n0(n0)
    n_arr = np.atleast_1d(np.asarray(n, dtype=np.int64))
    if np.any(n_arr < 0):
        raise ValueError("n must be >= 0")
    n_max = int(n_arr.max()) if n_arr.size else 0
    i = np.arange(1, n_max + 1)
    factors = np.clip(1.0 - 2.0 / np.maximum(n0 - i, 1), 0.0, None)
    factors[n0 - i <= 2] = 0.0
    prod = np.concatenate([[1.0], np.cumprod(factors)])
    out = z0 * prod[n_arr]
    return out if np.ndim(n) else out[0]


def n_c_predicted(z0: float, zc: float, n0: int) -> float:
    """eq. 6: the critical number of extractions, ln(z_c/z_0) / ln(1 - 2/N0)."""
    _check_n0(n0)
    if not (z0 > 0 and zc > 0):
        raise ValueError(f"z0 and zc must be > 0, got z0 = {z0}, zc = {zc}")
    return math.log(zc / z0) / math.log(1.0 - 2.0 / n0)


def paper_n_c(n0: int) -> int:
    """The extraction at which a pile of N0 spheres is expected to collapse: eq. 6 with the paper's
    z_0 and z_c, rounded up to a whole extraction (at least 1; 1 for N0 <= 2)."""
    if not (isinstance(n0, (int, np.integer)) and n0 > 2):
        return 1
    return max(1, math.ceil(n_c_predicted(PAPER_Z0, PAPER_ZC, n0)))


def n_c_exact(z0: float, zc: float, n0: int) -> int | None:
    """The first n at which eq. 5 falls to z_c or below (no small-i approximation); None if never."""
    _check_n0(n0)
    z = z_mean_model(z0, n0, np.arange(n0 - 2))
    hit = np.flatnonzero(z <= zc)
    return int(hit[0]) if hit.size else None


def phi_c(n_c: float, n0: int) -> float:
    """eq. 7: the critical packing fraction phi_HE (1 - n_c/N0)."""
    _check_n0(n0)
    return PHI_HE * (1.0 - n_c / n0)


@dataclass(frozen=True)
class Estimate:
    """Mean, standard deviation (ddof = 1; 0 for one value), min and max of a set of values."""

    mean: float
    std: float
    min: float
    max: float
    count: int

    @classmethod
    def of(cls, values: Iterable[float | None]) -> "Estimate":
        v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
        if v.size == 0:
            return cls(math.nan, math.nan, math.nan, math.nan, 0)
        std = float(v.std(ddof=1)) if v.size > 1 else 0.0
        return cls(float(v.mean()), std, float(v.min()), float(v.max()), int(v.size))

    def __str__(self) -> str:
        return f"{self.mean:.3f} +- {self.std:.3f} [{self.min:.3f}, {self.max:.3f}] (N = {self.count})"


def n_c_band(z0: float, zc: Estimate | tuple[float, float, float], n0: int) -> tuple[float, float, float]:
    """(n_c for the mean z_c, n_c for z_c max, n_c for z_c min): eq. 6 over the band of z_c.
    A larger z_c means an earlier collapse, so the band's low end comes from z_c max."""
    mean, lo, hi = (zc.mean, zc.min, zc.max) if isinstance(zc, Estimate) else zc
    return n_c_predicted(z0, mean, n0), n_c_predicted(z0, hi, n0), n_c_predicted(z0, lo, n0)


@dataclass(frozen=True)
class ModelFit:
    """The model's inputs estimated from a set of runs and what follows for one N0."""

    z0: Estimate
    zc: Estimate
    n_c: Estimate  # measured
    n0: int
    n_c_model: tuple[float, float, float]  # eq. 6 at (mean, band low, band high)
    phi_c: float  # eq. 7 from the model's n_c
    phi_c_measured: float  # eq. 7 from the measured mean n_c

    def report(self) -> str:
        m, lo, hi = self.n_c_model
        return (f"N0 = {self.n0}: z0 = {self.z0}\n  z_c = {self.zc}\n  n_c measured = {self.n_c}\n"
                f"  n_c model (eq. 6) = {m:.1f} [{lo:.1f}, {hi:.1f}] from the z_c band\n"
                f"  phi_c (eq. 7) = {self.phi_c:.3f} from the model's n_c, {self.phi_c_measured:.3f} from the measured n_c")


def fit_runs(summaries: Sequence[dict]) -> ModelFit:
    """Estimate z_0, z_c and n_c from run summaries (``summary.json`` dicts) of one N0; runs without an
    avalanche enter z_0 only."""
    if not summaries:
        raise ValueError("no runs given")
    n0s = {int(s["N0"]) for s in summaries}
    if len(n0s) != 1:
        raise ValueError(f"runs of one N0 expected, got N0 = {sorted(n0s)}")
    n0 = n0s.pop()
    z0 = Estimate.of(s.get("z0") for s in summaries)
    zc = Estimate.of(s.get("z_c") for s in summaries if s.get("regime") == "triggered")
    nc = Estimate.of(s.get("n_c") for s in summaries if s.get("regime") == "triggered")
    if zc.count == 0:
        band = (math.nan, math.nan, math.nan)
        phi = math.nan
    else:
        band = n_c_band(z0.mean, zc, n0)
        phi = phi_c(band[0], n0)
    phi_measured = phi_c(nc.mean, n0) if nc.count else math.nan
    return ModelFit(z0, zc, nc, n0, band, phi, phi_measured)


def fit_runs_per_n0(summaries: Sequence[dict]) -> list[ModelFit]:
    """``fit_runs`` for the summaries of each N0, in increasing N0."""
    by_n0: dict[int, list[dict]] = {}
    for s in summaries:
        by_n0.setdefault(int(s["N0"]), []).append(s)
    return [fit_runs(group) for _, group in sorted(by_n0.items())]
