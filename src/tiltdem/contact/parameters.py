"""Contact coefficients from physical inputs: stiffness, restitution, friction.

The law itself (``law.py``) takes per-contact coefficients kn, kt, cn, ct, mu. This module turns the
paper's inputs (kn, kt = 0.5 kn, restitution e = 0.7, mu = 0.7) into those coefficients, for the two
contact families of the experiment: sphere-sphere and sphere-wall (floor and fence plates).

Choices, each a named option (see docs/physics.md):

* ``normal_damping``: ``"clamped_exact"`` (default) picks cn so that the *clamped* law (force never
  attractive) has restitution exactly e (Schwager & Poeschel 2007; YADE's ``find_cn_from_en`` solves
  the same equation to 1 %); ``"classic"`` uses the unclamped formula cn = 2 zeta sqrt(k m_eff).
* ``wall_mass``: ``"rigid"`` (default) uses m_eff = m for sphere-wall contacts, since walls do not
  recoil; ``"yade"`` uses m/2 as YADE does for massless walls.
* ``tangential_damping``: ``"restitution"`` (default) sets ct from e_t with the tangential effective
  mass (2/7) m_eff of solid spheres; ``"none"`` sets ct = 0, as YADE's Young+en route does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

NormalDamping = Literal["clamped_exact", "classic"]
WallMass = Literal["rigid", "yade"]
TangentialDamping = Literal["restitution", "none"]


def restitution_clamped(cn: float, kn: float, m_eff: float) -> float:
    """Restitution of the linear spring-dashpot whose force is cut at zero (never attractive).

    Schwager & Poeschel, Phys. Rev. E 75, 051304 (2007); the same three cases as YADE's
    ``get_en_from_cn``. Units: cn [N s/m], kn [N/m], m_eff [kg]; returns e (dimensionless).
    """
    if cn <= 0.0:
        return 1.0
    beta = cn / (2.0 * m_eff)
    omega0 = math.sqrt(kn / m_eff)
    if beta < omega0:
        omega = math.sqrt(omega0 * omega0 - beta * beta)
        # atan2 joins the two under-damped cases of the paper (beta below / above omega0/sqrt 2).
        phase = math.pi - math.atan2(2.0 * beta * omega, omega * omega - beta * beta)
        return math.exp(-beta / omega * phase)
    if beta == omega0:
        return math.exp(-2.0)  # critical damping: limit of both neighbouring branches
    big_omega = math.sqrt(beta * beta - omega0 * omega0)
    return math.exp(-beta / big_omega * math.log((beta + big_omega) / (beta - big_omega)))


def restitution_classic(cn: float, kn: float, m_eff: float) -> float:
    """Restitution of the unclamped linear spring-dashpot, e = exp(-pi beta / omega)."""
    beta = cn / (2.0 * m_eff)
    omega0 = math.sqrt(kn / m_eff)
    if beta >= omega0:
        return 0.0
    return math.exp(-math.pi * beta / math.sqrt(omega0 * omega0 - beta * beta))


def damping_ratio(e: float) -> float:
    """Classic damping ratio zeta = -ln e / sqrt(pi^2 + ln^2 e) for restitution e in (0, 1]."""
    if e >= 1.0:
        return 0.0
    le = math.log(e)
    return -le / math.sqrt(math.pi**2 + le * le)


def cn_classic(e: float, kn: float, m_eff: float) -> float:
    """Normal dashpot [N s/m] giving restitution e for the unclamped law."""
    return 2.0 * damping_ratio(e) * math.sqrt(kn * m_eff)


def cn_clamped_exact(e: float, kn: float, m_eff: float) -> float:
    """Normal dashpot [N s/m] giving restitution e for the clamped law, solved to machine precision.

    Bisection on ``restitution_clamped``, which decreases monotonically with cn (to the critical
    value and beyond), so the root is unique.
    """
    if not 0.0 < e <= 1.0:
        raise ValueError(f"restitution must be in (0, 1], got {e}")
    if e == 1.0:
        return 0.0
    lo, hi = 0.0, 2.0 * math.sqrt(kn * m_eff)  # hi = critical damping, e = exp(-2) = 0.135
    hi = max(hi, 1e-300)  # kn m_eff can underflow to 0 for absurd inputs: the doubling still ends
    for _ in range(4000):
        if not restitution_clamped(hi, kn, m_eff) > e:
            break
        hi *= 2.0
    else:
        raise ValueError(f"restitution {e} cannot be reached with kn = {kn} N/m, m_eff = {m_eff} kg")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if restitution_clamped(mid, kn, m_eff) > e:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * hi:
            break
    return 0.5 * (lo + hi)


def ct_from_restitution(e_t: float, kt: float, m_eff: float) -> float:
    """Tangential dashpot [N s/m]: damping ratio of e_t with the tangential mass (2/7) m_eff."""
    return 2.0 * damping_ratio(e_t) * math.sqrt(kt * (2.0 / 7.0) * m_eff)


# the columns of ``ContactLaw.coefficient_table()`` (the kernels' ``coef``), in this order
COEF_COLUMNS = ("kn", "kt", "cn", "ct", "mu")
KN, KT, CN, CT, MU = range(len(COEF_COLUMNS))


@dataclass(frozen=True)
class ContactCoefficients:
    """Per-contact coefficients of one contact family (all SI)."""

    kn: float  # normal stiffness [N/m]
    kt: float  # tangential stiffness [N/m]
    cn: float  # normal dashpot [N s/m]
    ct: float  # tangential dashpot [N s/m]
    mu: float  # Coulomb friction coefficient [-]
    m_eff: float  # effective mass used for the damping [kg]


@dataclass(frozen=True)
class ContactLaw:
    """Coefficients for sphere-sphere and sphere-wall contacts, built from physical inputs."""

    sphere: ContactCoefficients
    wall: ContactCoefficients

    def coefficient_table(self) -> np.ndarray:
        """The coefficients as the kernels read them: (2, 5) float64, row 0 sphere-sphere, row 1
        sphere-wall; columns ``COEF_COLUMNS`` (kn [N/m], kt [N/m], cn [N s/m], ct [N s/m], mu [-])."""
        return np.array([[getattr(c, name) for name in COEF_COLUMNS] for c in (self.sphere, self.wall)],
                        dtype=np.float64)

    @classmethod
    def from_restitution(
        cls,
        mass: float,
        kn: float = 1.0e4,
        kt_ratio: float = 0.5,
        e_n: float = 0.7,
        e_t: float = 0.7,
        mu: float = 0.7,
        mu_wall: float | None = None,
        normal_damping: NormalDamping = "clamped_exact",
        wall_mass: WallMass = "rigid",
        tangential_damping: TangentialDamping = "restitution",
    ) -> "ContactLaw":
        """The paper's law: mass [kg] of one sphere, kn [N/m] per contact, kt = kt_ratio kn."""
        kt = kt_ratio * kn
        m_ss = 0.5 * mass
        m_sw = mass if wall_mass == "rigid" else 0.5 * mass
        cn_rule = cn_clamped_exact if normal_damping == "clamped_exact" else cn_classic

        def family(m_eff: float, mu_: float) -> ContactCoefficients:
            ct = ct_from_restitution(e_t, kt, m_eff) if tangential_damping == "restitution" else 0.0
            return ContactCoefficients(kn=kn, kt=kt, cn=cn_rule(e_n, kn, m_eff), ct=ct, mu=mu_, m_eff=m_eff)

        return cls(sphere=family(m_ss, mu), wall=family(m_sw, mu if mu_wall is None else mu_wall))

    def max_frequency(self) -> float:
        """Highest contact angular frequency [rad/s] over the two families, normal and tangential.

        Tangential: a solid sphere's contact point has effective inertia (2/7) m_eff.
        """
        w = 0.0
        for c in (self.sphere, self.wall):
            w = max(w, math.sqrt(c.kn / c.m_eff), math.sqrt(c.kt / ((2.0 / 7.0) * c.m_eff)))
        return w

    def max_stable_dt(self, *, fraction: float = 0.2) -> float:
        """Largest time step [s] we accept: ``fraction`` of the shortest half period pi/omega_max
        (the masses are the families' effective masses; ``fraction`` is keyword-only, so that a call
        that still passes a sphere mass fails instead of taking it for the fraction).

        YADE's explicit scheme was measured stable to 0.2 tc and marginal at 0.3 tc
        (docs/physics.md, "Integration"); 0.2 of the stiffest half period keeps that margin.
        """
        return fraction * math.pi / self.max_frequency()
