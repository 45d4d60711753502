"""Contact coefficients against the numbers of experiment.md / contact-law.md."""

import math

import pytest
from conftest import MASS

from tiltdem.contact.parameters import (
    ContactLaw,
    cn_clamped_exact,
    cn_classic,
    damping_ratio,
    restitution_clamped,
    restitution_classic,
)

pytestmark = pytest.mark.unit


def test_spec_values(law):
    # experiment.md quotes 4 significant digits: cn = 0.9356 / 1.3231, ct = 0.3264 / 0.4616 N s/m
    assert law.sphere.cn == pytest.approx(0.93556, abs=1e-5)
    assert law.wall.cn == pytest.approx(1.32308, abs=1e-5)
    assert law.sphere.ct == pytest.approx(0.3264, abs=1e-4)
    assert law.wall.ct == pytest.approx(0.4616, abs=1e-4)
    assert law.sphere.kt == 0.5 * law.sphere.kn


def test_clamped_inverse_is_exact():
    # bisection to machine precision: the forward formula gives back e to 1e-12
    for e in (0.1, 0.3, 0.5, 0.7, 0.9, 0.99):
        cn = cn_clamped_exact(e, 1e4, MASS / 2)
        assert restitution_clamped(cn, 1e4, MASS / 2) == pytest.approx(e, abs=1e-12)


def test_classic_values():
    # contact-law.md section 5: classic cn = 0.86356 (m/2), zeta = 0.1128
    assert cn_classic(0.7, 1e4, MASS / 2) == pytest.approx(0.86356, abs=1e-5)
    assert damping_ratio(0.7) == pytest.approx(0.1128, abs=1e-4)
    assert restitution_classic(cn_classic(0.7, 1e4, MASS / 2), 1e4, MASS / 2) == pytest.approx(0.7, abs=1e-12)


def test_clamped_branches_are_continuous():
    # the three Schwager-Poeschel cases join continuously (beta = omega0/sqrt2 and beta = omega0)
    k, m = 1e4, 1e-3
    w0 = math.sqrt(k / m)
    for beta in (w0 / math.sqrt(2), w0):
        cn = 2 * m * beta
        lo, hi = restitution_clamped(cn * (1 - 1e-7), k, m), restitution_clamped(cn * (1 + 1e-7), k, m)
        assert lo == pytest.approx(hi, abs=1e-5)


def test_options():
    yade = ContactLaw.from_restitution(mass=MASS, wall_mass="yade", tangential_damping="none")
    assert yade.wall.cn == pytest.approx(yade.sphere.cn)
    assert yade.wall.ct == 0.0 and yade.sphere.ct == 0.0


def test_stable_dt_accepts_default(law):
    assert 4e-5 < law.max_stable_dt() < 1e-3
    # the stiffest mode of the paper's law: the sphere-sphere tangential one, kt = 0.5 kn on (2/7) m/2
    omega = math.sqrt(0.5e4 / ((2.0 / 7.0) * 0.5 * MASS))
    assert law.max_stable_dt() == pytest.approx(0.2 * math.pi / omega, rel=1e-12)
    assert law.max_stable_dt(fraction=0.1) == pytest.approx(0.5 * law.max_stable_dt(), rel=1e-12)
    with pytest.raises(TypeError):  # the sphere mass it once took is refused, not read as the fraction
        law.max_stable_dt(MASS)
