"""The energy balance (engine.energy): it closes, it knows the dissipation of a collision, it has the
same bits serial and threaded, it survives a restart, and it leaves the trajectory alone.

The balance is exact by construction of its discrete forms (docs/physics.md, "Energy balance"):
the kinetic energy at the half steps changes by exactly dt F . vb with the mid-step velocities vb,
the potential at the mid-step positions by exactly -dt m g . vb, and the springs' works are
accumulated, their state function reported beside them with the difference as ``E_integrator``.
What is left in ``E_residual`` is round-off: measured 1e-14 to 1e-11 of ``E_scale`` (the energy
that moved through the balance). The tests ask for 1e-9: far above that round-off (a run of 1e5
steps adds 1e5 rounding errors of 1e-16 of the step's terms), far below any forgotten term (a
missing contact part or the wall timing shows as 1e-4 or more).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import MASS, RADIUS

from tiltdem import Scene
from tiltdem.config import RunConfig
from tiltdem.engine import energy as EN
from tiltdem.engine import loop as L
from tiltdem.protocol.experiment import Experiment, build_scene

D = 2 * RADIUS
RESIDUAL_TOL = 1e-9

# 90 spheres, short stages with a shake of 0.2 s period, three extractions (removals included)
SHORT = dict(scale=1, settle_time=0.2, shake_time=0.4, shake_period=0.2, rest_time=0.1, interval=0.3,
             max_extractions=3, energy_balance=True)


def relative_residual(terms) -> float:
    return abs(terms["E_residual"]) / terms["E_scale"]


@pytest.mark.parametrize("variant", [dict(), dict(restitution=1.0, tangential_restitution=1.0),
                                     dict(cundall_damping=0.2)], ids=["default", "undamped", "cundall"])
def test_balance_closes_over_a_protocol_run(tmp_path, variant):
    """Settle, shake (floor and fence moving), rest and three extractions (imposed motion, removal
    above the floor): the residual stays round-off in every trace sample and table row, and every
    term that should work here does."""
    from tiltdem.analysis.run import Run

    cfg = RunConfig.build(**SHORT, **variant)
    result = Experiment(cfg).run(tmp_path)
    rows = result.rows
    for row in rows:
        assert relative_residual(row) < RESIDUAL_TOL, row
    last = rows[-1]
    assert last["W_shake"] != 0.0 and last["W_extraction"] > 0.0 and last["E_removed"] != 0.0
    if variant.get("restitution") == 1.0:  # no dashpots: only Coulomb sliding dissipates
        assert last["D_normal"] == 0.0 and last["D_tangential"] == 0.0 and last["D_sliding"] > 0.0
    else:
        assert last["D_normal"] > 0.0 and last["D_tangential"] > 0.0
    assert (last["D_cundall"] > 0.0) == ("cundall_damping" in variant)
    # the leapfrog's discretisation error of the springs, measured 4e-5 to 8e-3 of the scale: the
    # contacts that open or close within a step (O((omega dt)^2) = 1e-2 of their energy each)
    assert abs(last["E_integrator"]) < 1e-2 * last["E_scale"]
    with Run(tmp_path) as run:
        tr = run.trace
        assert list(tr.columns) == list(L.TRACE_COLUMNS)
        assert len(tr) > 100 and (np.abs(tr["E_residual"]) / tr["E_scale"]).max() < RESIDUAL_TOL
        # the trace's E_kinetic is the sum of its two parts
        np.testing.assert_allclose(tr["E_kinetic"], tr["E_kin_trans"] + tr["E_kin_rot"], rtol=1e-12, atol=1e-30)
        assert list(run.table.columns[-len(EN.COLUMNS):]) == list(EN.COLUMNS)


@pytest.mark.unit
def test_head_on_collision_dissipates_one_minus_e_squared(law):
    """Two spheres meet head-on at 1 m/s: the normal dashpot takes (1 - e^2) of the relative kinetic
    energy, with e the restitution they come apart with; nothing else dissipates."""
    sc = Scene(dt=1e-6, gravity=(0, 0, 0), contact=law, energy_balance=True)
    sc.add_spheres([[0, 0, 0], [D + 1e-9, 0, 0]], radius=RADIUS, mass=MASS, velocities=[[0.5, 0, 0], [-0.5, 0, 0]])
    k_rel = 0.5 * (MASS / 2) * 1.0**2  # the kinetic energy of the relative motion (reduced mass)
    sc.run(time=3e-3)
    assert len(sc.contacts()) == 0
    e = sc.velocities[1, 0] - sc.velocities[0, 0]
    terms = sc.energy_terms()
    # against the measured restitution: only the springs' discretisation error, (omega dt)^2 = 7e-6
    # of the collision's energy (measured 8e-7), separates the two
    assert terms["D_normal"] == pytest.approx((1 - e**2) * k_rel, rel=1e-5)
    # against the law's e = 0.7: the leapfrog's half-step dashpot velocity moves e by 3e-4 at this
    # dt (test_closed_form), so 1 - e^2 by 6e-4
    assert terms["D_normal"] == pytest.approx((1 - 0.7**2) * k_rel, rel=1e-3)
    assert abs(terms["D_tangential"]) < 1e-15 * k_rel and terms["D_sliding"] == 0.0
    assert terms["E_el_normal"] == 0.0 and abs(terms["E_integrator"]) < 1e-5 * k_rel
    assert relative_residual(terms) < RESIDUAL_TOL


@pytest.mark.unit
def test_sliding_on_the_floor_is_coulomb_loss(law):
    """A sphere thrown flat on the floor slides, then rolls at 5/7 of its speed: it loses 2/7 of its
    kinetic energy, nearly all of it to Coulomb sliding (the tangential dashpot only acts once the
    contact sticks); the balance closes."""
    sc = Scene(dt=1e-5, gravity=(0, 0, -9.8), contact=law, energy_balance=True)
    sc.add_spheres([[0, 0, RADIUS - MASS * 9.8 / law.wall.kn]], radius=RADIUS, mass=MASS, velocities=[[1.0, 0, 0]])
    sc.add_floor(0.0)
    k0 = 0.5 * MASS * 1.0**2
    sc.run(time=0.2)
    terms = sc.energy_terms()
    # the rolling speed is 5/7 to 0.2 % (test_closed_form), so the loss 2/7 k0 to 1 %
    lost = terms["D_sliding"] + terms["D_tangential"] + terms["D_normal"]
    assert lost == pytest.approx(2 / 7 * k0, rel=1e-2)
    assert terms["D_sliding"] > 0.99 * lost
    # the capped spring's force times the slip, evaluated with v(n-1/2): a first-order error
    # (dt / sliding time ~ 1e-3 of the loss, measured 2e-4 at this dt)
    assert abs(terms["E_integrator"]) < 1e-3 * lost
    assert relative_residual(terms) < RESIDUAL_TOL


@pytest.mark.unit
def test_shaken_floor_work_matches_the_losses(law):
    """A sphere resting on a floor that shakes sideways at 1 m/s (it slides): the floor's work goes
    into sliding and the dashpots, to the springs' discretisation error only."""
    sc = Scene(dt=4e-5, gravity=(0, 0, -9.8), contact=law, energy_balance=True)
    sc.add_spheres([[0, 0, RADIUS - MASS * 9.8 / law.wall.kn]], radius=RADIUS, mass=MASS)
    sc.add_floor(0.0)
    sc.set_container_motion((1.0, 0, 0), period=0.2, start=0.0, end=0.4)
    sc.run(time=0.5)  # the sphere has stopped again
    terms = sc.energy_terms()
    assert terms["W_shake"] > 1e-4
    # the walls' powers are taken with their mid-step velocities: measured 8e-8 of the work (with
    # the wall velocity at the start of the step instead it was 5e-3)
    assert abs(terms["E_integrator"]) < 1e-6 * terms["W_shake"]
    assert relative_residual(terms) < RESIDUAL_TOL


def test_serial_and_threaded_give_the_same_energies_and_trajectory():
    """The energy terms are per-pair and per-sphere rows summed serially in a fixed order: the
    serial step and the threaded one on 1 and 2 threads give the same bits, through rebuilds, a
    removal and the sliding after it; and tracking energy leaves the trajectory as it is."""
    runs = {}
    for name, threads, split, track in (("off", 1, False, False), ("serial", 1, False, True),
                                        ("split1", 1, True, True), ("split2", 2, True, True)):
        scene, _ = build_scene(RunConfig.build(scale=1, theta=30.0, energy_balance=track))
        scene.set_threads(threads, threaded_passes=split)
        scene.enable_trace(50, 100)
        scene.set_container_motion((0.1, 0, 0), period=0.05, start=0.0, end=0.02)
        scene.run(steps=1000)
        scene.remove([5])
        scene.run(steps=500)
        runs[name] = scene
    ref = runs["serial"]
    assert ref.kinetic_energy() > 1e-6 and ref.energy[EN.E_REMOVED] != 0.0
    for other in ("off", "split1", "split2"):
        for bundle in ("spheres", "pairs", "walls"):
            for a, b in zip(getattr(ref, bundle), getattr(runs[other], bundle)):
                np.testing.assert_array_equal(a, b)
    for other in ("split1", "split2"):
        np.testing.assert_array_equal(ref.energy, runs[other].energy)
        np.testing.assert_array_equal(ref.trace_rows(), runs[other].trace_rows())
    assert len(runs["off"].trace_rows()) == 30
    assert np.isnan(runs["off"].trace_rows()[:, 3:]).all() and math.isnan(runs["off"].energy_terms()["E_residual"])
    assert relative_residual(ref.energy_terms()) < RESIDUAL_TOL


def test_state_and_checkpoint_continue_the_totals(tmp_path):
    """Scene.state holds the accumulators: a scene loaded from it (through a checkpoint file)
    continues the same totals bit for bit."""
    from tiltdem.storage.checkpoint import read_checkpoint, write_checkpoint

    cfg = RunConfig.build(scale=1, energy_balance=True)
    a, _ = build_scene(cfg)
    a.run(steps=800)
    write_checkpoint(tmp_path, a.state(), {"n": 0}, [], [])
    b, _ = build_scene(cfg)
    state, _, _, _ = read_checkpoint(tmp_path)
    b.load_state(state)
    for scene in (a, b):
        scene.impose_velocity([7], (0.0, 0.0, 0.5), remove_above=RADIUS + D)
        scene.run(steps=3000)
    assert a.energy[EN.E_REMOVED] != 0.0 and a.energy[EN.W_EXTRACTION] > 0.0
    np.testing.assert_array_equal(a.energy, b.energy)
    assert a.energy_terms() == b.energy_terms()


def test_resumed_run_has_the_same_energy_columns(tmp_path):
    """A run killed in an interval and resumed from its checkpoint writes the same table, energy
    columns included, as the run without the interruption."""
    import json

    from tiltdem.protocol.experiment import run_experiment

    cfg = RunConfig.build(**SHORT, checkpoint_every=1)
    run_experiment(cfg, tmp_path / "ref")

    class Stop(Exception):
        pass

    def crash(info):
        if info["n"] == 2 and info["stage"] == "extract":
            raise Stop()

    with pytest.raises(Stop):
        Experiment(cfg).run(tmp_path / "cut", progress=crash)
    exp = Experiment.resume(tmp_path / "cut")
    exp.run(tmp_path / "cut")
    ref_csv = (tmp_path / "ref" / "extractions.csv").read_text()
    assert (tmp_path / "cut" / "extractions.csv").read_text() == ref_csv
    assert "E_residual" in ref_csv.splitlines()[0]
    assert json.loads((tmp_path / "cut" / "summary.json").read_text())["resumes"] == 1


def test_without_energy_balance_the_columns_are_empty_and_the_trace_has_three(tmp_path):
    """The default (energy_balance = false): NaN energy columns in the run file's table (empty in
    the CSV), the trace as before (t, E_kinetic, N_active)."""
    from tiltdem.analysis.run import Run

    cfg = RunConfig.build(**dict(SHORT, energy_balance=False, max_extractions=1))
    result = Experiment(cfg).run(tmp_path)
    assert not set(EN.COLUMNS) & set(result.rows[-1])  # rows in memory (and checkpoints) go without
    with Run(tmp_path) as run:
        assert list(run.trace.columns) == ["t", "E_kinetic", "N_active"]
        assert run.table["E_residual"].isna().all()


@pytest.mark.unit
def test_imposed_velocity_and_removal_from_python_are_booked(law):
    """Energy changed from Python (a velocity imposed, a sphere removed) goes to W_extraction and
    E_removed: the balance still closes."""
    sc = Scene(dt=1e-5, gravity=(0, 0, -9.8), contact=law, energy_balance=True)
    sc.add_spheres([[0, 0, RADIUS], [D, 0, RADIUS], [2 * D, 0, RADIUS]], radius=RADIUS, mass=MASS)
    sc.add_floor(0.0)
    sc.run(steps=2000)
    sc.impose_velocity([1], (0.0, 0.0, 0.3))
    sc.run(steps=2000)
    sc.remove([0])
    sc.run(steps=2000)
    terms = sc.energy_terms()
    assert terms["W_extraction"] > 0.5 * MASS * 0.3**2 and terms["E_removed"] != 0.0
    assert relative_residual(terms) < RESIDUAL_TOL


@pytest.mark.unit
def test_elastic_energy_of_a_sphere_at_rest_in_a_corner():
    """An independent check of the elastic state functions (which the residual cannot see, being
    balanced by E_integrator): a sphere at rest on the floor against a tall plate (a face contact),
    gravity tilted by 20 degrees towards the plate. Without friction the overlaps are
    m g cos(theta) / kn (floor) and m g sin(theta) / kn (plate), so E_el_normal = (m g)^2 / (2 kn)
    and E_el_tangential = 0. With friction the landing wedges the sphere (statically indeterminate:
    the springs keep a load), and the energies must be those of the contacts Scene.contacts reports,
    1/2 kn delta^2 and |F_t|^2 / (2 kt) (at rest the tangential force is the spring's). After 0.5 s
    the dashpots have damped the landing to round-off: 1e-9 relative."""
    from tiltdem import ContactLaw

    g, th = 9.8, math.radians(20.0)
    for mu in (0.0, 0.7):
        law = ContactLaw.from_restitution(mass=MASS, mu=mu)
        sc = Scene(dt=4e-5, gravity=(0.0, -g * math.sin(th), -g * math.cos(th)), contact=law, energy_balance=True)
        sc.add_spheres([[0.0, RADIUS, RADIUS]], radius=RADIUS, mass=MASS)
        sc.add_floor(0.0)
        sc.add_plate((-0.1, -0.004, 0.0), (0.1, 0.0, 4 * RADIUS))
        sc.run(time=0.5)
        terms = sc.energy_terms()
        c = sc.contacts()
        assert len(c) == 2 and np.abs(sc.velocities).max() < 1e-9
        kn, kt = law.wall.kn, law.wall.kt
        if mu == 0.0:
            assert terms["E_el_normal"] == pytest.approx((MASS * g) ** 2 / (2.0 * kn), rel=1e-9)
            assert terms["E_el_tangential"] == 0.0
        else:
            assert terms["E_el_tangential"] > 0.0
        assert terms["E_el_normal"] == pytest.approx(0.5 * kn * (c.overlap ** 2).sum(), rel=1e-9)
        assert terms["E_el_tangential"] == pytest.approx((c.ft ** 2).sum() / (2.0 * kt), rel=1e-9, abs=1e-30)
        # the potential m g z (6e-4 J) is 1e4 times the energy that moves here (E_scale ~ 1e-7 J):
        # its round-off over 12 500 steps is 1e-9 of the scale, hence 1e-7 here
        assert relative_residual(terms) < 1e-7
