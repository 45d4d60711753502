"""The statistical model (paper eqs. 4-7) against the paper's own numbers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tiltdem import model as M
from tiltdem.cli import main

pytestmark = pytest.mark.unit


def test_n_c_for_the_paper_system():
    # paper: n_c = 84.9 for N0 = 846, z0 = 5.22, zc = 4.27; it quotes one decimal, so 0.05
    assert M.n_c_predicted(5.22, 4.27, 846) == pytest.approx(84.9, abs=0.05)


def test_phi_c():
    # paper: phi_c = 0.82 for n_c/N0 = 0.10; two digits quoted, so 0.005
    assert M.phi_c(84.6, 846) == pytest.approx(0.82, abs=0.005)
    assert M.PHI_HE == pytest.approx(0.9069, abs=1e-4)
    assert M.phi_c(0, 846) == M.PHI_HE


def test_eq5_is_the_recursion_eq4():
    # the product form and the recursion are the same arithmetic up to rounding: 1e-12 relative
    for n0 in (90, 846, 2370):
        n = n0 // 3
        np.testing.assert_allclose(M.z_mean_model(5.22, n0, np.arange(n + 1)), M.z_mean_recursive(5.22, n0, n),
                                   rtol=1e-12)
    assert M.z_mean_model(5.22, 846, 0) == 5.22


def test_recursion_with_measured_n_in():
    # with N_in(k) = N0 - k given explicitly the recursion is unchanged; with fewer spheres z falls faster
    n0 = 90
    same = M.z_mean_recursive(4.7, n0, 10, n_in=[n0 - k for k in range(1, 11)])
    np.testing.assert_allclose(same, M.z_mean_recursive(4.7, n0, 10), rtol=1e-15)
    fewer = M.z_mean_recursive(4.7, n0, 10, n_in=[n0 - 5 - k for k in range(1, 11)])
    assert fewer[-1] < same[-1]


def test_exact_crossing_brackets_zc():
    n = M.n_c_exact(5.22, 4.27, 846)
    z = M.z_mean_model(5.22, 846, np.array([n - 1, n]))
    assert z[0] > 4.27 >= z[1]
    # eq. 6 drops the i in N0 - i: it overestimates n_c by a few percent here (84.9 vs 81)
    assert 0 < M.n_c_predicted(5.22, 4.27, 846) - n < 0.06 * n


def test_band_and_estimates():
    est = M.Estimate.of([4.1, 4.3, None, float("nan"), 4.5])
    assert est.count == 3 and est.mean == pytest.approx(4.3) and est.std == pytest.approx(0.2)
    assert (est.min, est.max) == (4.1, 4.5)
    mean, lo, hi = M.n_c_band(5.22, (4.27, 3.98, 4.51), 846)
    assert lo < mean < hi  # a higher zc means an earlier collapse
    assert mean == pytest.approx(84.9, abs=0.05)
    assert math.isnan(M.Estimate.of([]).mean)


def test_fit_runs():
    runs = [{"N0": 846, "z0": 5.2, "z_c": 4.2, "n_c": 80, "regime": "triggered"},
            {"N0": 846, "z0": 5.3, "z_c": 4.4, "n_c": 70, "regime": "triggered"},
            {"N0": 846, "z0": 5.25, "z_c": None, "n_c": None, "regime": "none"}]
    fit = M.fit_runs(runs)
    assert fit.z0.count == 3 and fit.zc.count == 2 and fit.n_c.mean == 75
    assert fit.n_c_model[0] == pytest.approx(M.n_c_predicted(5.25, 4.3, 846))
    assert "n_c model" in fit.report()
    with pytest.raises(ValueError, match="one N0"):
        M.fit_runs(runs + [{"N0": 90, "z0": 4.7, "regime": "none"}])


def test_bad_input():
    with pytest.raises(ValueError, match="n0"):
        M.n_c_predicted(5.22, 4.27, 2)
    with pytest.raises(ValueError, match="z0"):
        M.n_c_predicted(0.0, 4.27, 846)


def test_cli_model(capsys):
    assert main(["model", "--z0", "5.22", "--zc", "4.27", "--n0", "846"]) == 0
    out = capsys.readouterr().out
    assert "n_c = 84.9" in out and "phi_c = 0.816" in out
    assert main(["model", "--z0", "5.22", "--n0", "846"]) == 2
    assert "--zc" in capsys.readouterr().err
    assert main(["model", "--z0", "5.22", "--zc", "-1", "--n0", "846"]) == 2


def test_the_papers_numbers_and_eq6_live_only_in_model_py():
    """The paper's z_0, z_c, its z_c band, phi_HE and its lower critical angle are numbers of
    model.py; no other module writes them as literals or derives eq. 6's ln(1 - 2/N0) again."""
    import ast
    from pathlib import Path

    import tiltdem

    paper = {M.PAPER_Z0, M.PAPER_ZC, M.PAPER_ZC_MIN, M.PAPER_ZC_MAX, M.PAPER_LOWER_CRITICAL_ANGLE, round(M.PHI_HE, 4)}

    def is_eq6_log(node) -> bool:  # log(1 - 2 / x), whatever the spelling of 1 and 2
        if not (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None)) == "log"):
            return False
        arg = node.args[0] if node.args else None
        return (isinstance(arg, ast.BinOp) and isinstance(arg.op, ast.Sub) and isinstance(arg.right, ast.BinOp)
                and isinstance(arg.right.op, ast.Div) and getattr(arg.left, "value", None) == 1
                and getattr(arg.right.left, "value", None) == 2)

    found = []
    package = Path(tiltdem.__file__).parent
    for path in sorted(package.rglob("*.py")):
        if path.name == "model.py" and path.parent == package:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and isinstance(node.value, float) and node.value in paper:
                found.append(f"{path.relative_to(package)}:{node.lineno}: {node.value}")
            if is_eq6_log(node):
                found.append(f"{path.relative_to(package)}:{node.lineno}: eq. 6")
    assert not found, found
    assert is_eq6_log(ast.parse("np.log(1.0 - 2.0 / n0)").body[0].value)  # the check itself sees one
