"""Checks against the paper's numbers (experiment.md, "The paper's results")."""

from __future__ import annotations

import pytest

from tiltdem.config import RunConfig
from tiltdem.protocol.experiment import run_experiment


def test_initial_coordination_846():
    # settle + shake + rest (4 s) of the 846-sphere lattice at 20 deg, then z0 (n = 0 only).
    # The paper: z0 = 5.22 in the text, 5.25 in its Fig. 5; z is sensitive to dt and to the
    # micrometre overlaps of the in-row contacts (experiment.md), so +-0.1 around them.
    result = run_experiment(RunConfig.build(scale=3, theta=20, max_extractions=0))
    z0 = result.summary["z0"]
    assert 5.12 <= z0 <= 5.35
    assert result.summary["N_out0"] == 0  # the hexagonal order survives the shake: nobody leaves


@pytest.mark.slow
def test_846_sphere_run_reaches_its_avalanche():
    # the paper's protocol to the avalanche (about 7 min on one core). The collapse is chaotic
    # (docs/physics.md: n_c moved from 56 to 65 with the order of floating-point operations), so the
    # bounds are statistical: three seeds gave n_c = 62, 50, 69 and z_c = 4.35, 4.79, 4.29; the paper
    # gives z_c = 4.27 with fluctuations 3.98..4.51 and the model n_c = 84.9. About two standard
    # deviations of our seeds either side, widened to contain the paper's values:
    s = run_experiment(RunConfig.build(scale=3, theta=20, seed=1)).summary
    assert s["regime"] == "triggered"
    assert 40 <= s["n_c"] <= 100
    assert 3.9 <= s["z_c"] <= 5.0
    assert s["n_s"] <= s["n_c"]
