"""Sleeping spheres (engine.sleep): a sphere at rest stops being integrated until a force wakes it.

Tolerances: a sleeping sphere stands exactly still (its position is not touched), and its frozen
contacts hold exactly their stored forces, so "exactly" below means bit for bit. Against the same
scene without sleeping, a sleeping sphere differs by what it would have moved at below
``sleep_speed`` (2e-9 m/s) and what its ignored imbalance (below ``wake_imbalance`` of its weight,
over the contact stiffness: 1e-4 x 3 um = 0.3 nm here) would have moved it: 1e-9 m is three times both.
"""

from __future__ import annotations

import numpy as np
import pytest
from conftest import MASS, RADIUS, needs_jit

from tiltdem import ContactLaw, Scene
from tiltdem.analysis.run import Run
from tiltdem.config import RunConfig
from tiltdem.errors import ConfigError
from tiltdem.protocol.experiment import Experiment, run_experiment
from tiltdem.storage.checkpoint import read_checkpoint

pytestmark = needs_jit("whole scenes run for a second of simulated time")

DT = 2e-5


def cluster(sleeping: bool, threads: int = 1, projectile: bool = False) -> Scene:
    """Five spheres in two hexagonal rows on a floor tilted by 20 deg, in a three-sided fence
    (plates), loading each other and the fence; with ``projectile``, a sixth rolling down at them
    from 8 R above the notch of the upper row."""
    law = ContactLaw.from_restitution(mass=MASS, kn=1e4, e_n=0.5, mu=0.5)
    g = 9.81
    th = np.radians(20.0)
    sc = Scene(dt=DT, gravity=(0.0, -g * np.sin(th), -g * np.cos(th)), contact=law, threads=threads,
               threaded_passes=threads > 1)
    sc.add_floor(0.0)
    R = RADIUS
    sc.add_plate((-R - 0.01, -R - 0.01, 0.0), (6 * R, -R, R))  # below the first row
    sc.add_plate((-R - 0.01, -R, 0.0), (-R, 8 * R, R))  # left
    sc.add_plate((5 * R, -R, 0.0), (5 * R + 0.01, 8 * R, R))  # right
    h = np.sqrt(3.0) * R
    pos = [[0, 0, R], [2 * R, 0, R], [4 * R, 0, R], [R, h, R], [3 * R, h, R]]
    sc.add_spheres(pos, radius=R, mass=MASS)
    if projectile:
        sc.add_spheres([[2 * R, h + 8 * R, R]], radius=R, mass=MASS)  # into the notch of the upper row
    if sleeping:
        sc.set_sleeping(True, speed=2e-9, time=0.02, imbalance=1e-5, wake=1e-4)
    return sc


PILE = slice(0, 5)


def test_a_pile_at_rest_falls_asleep_and_stands_exactly_still():
    sc = cluster(sleeping=True)
    sc.run(time=1.0)
    assert sc.asleep[PILE].all(), f"awake: {np.flatnonzero(~sc.asleep)}"
    before = sc.positions.copy(), sc.contacts().fn.copy(), sc.spheres.force.copy()
    steps = sc.sphere_steps
    sc.run(time=0.1)
    assert np.array_equal(sc.positions, before[0])
    assert np.array_equal(sc.contacts().fn, before[1])  # frozen contacts keep their forces
    assert np.allclose(sc.spheres.force, before[2], rtol=0, atol=1e-12)  # the sums add them back
    assert sc.sphere_steps == steps  # nobody integrated
    assert not sc.velocities.any()


def test_sleeping_leaves_the_pile_where_it_would_have_been():
    awake, asleep = cluster(sleeping=False), cluster(sleeping=True)
    for sc in (awake, asleep):
        sc.run(time=1.0)
    assert asleep.asleep.all()
    assert np.abs(awake.positions - asleep.positions).max() < 1e-9


def test_a_rolling_sphere_wakes_the_pile_it_hits():
    awake, asleep = cluster(sleeping=False, projectile=True), cluster(sleeping=True, projectile=True)
    for sc in (awake, asleep):
        sc.run(time=0.2)
    assert asleep.asleep[PILE].all() and not asleep.asleep[5]  # the pile sleeps, the projectile rolls
    rest = asleep.positions[PILE].copy()
    for sc in (awake, asleep):
        sc.run(time=1.0)  # it hits the upper row, which pushes the pile
    assert np.abs(asleep.positions[PILE] - rest).max() > 1e-7, "the pile did not wake"
    assert np.abs(awake.positions - asleep.positions).max() < 1e-9  # 1.3e-11 m measured


def test_threads_give_the_same_bits_with_sleeping():
    runs = []
    for threads in (1, 2):
        sc = cluster(sleeping=True, threads=threads, projectile=True)
        sc.run(time=1.2)
        runs.append((sc.positions, sc.velocities, sc.asleep, sc.sphere_steps))
    for a, b in zip(*runs):
        assert np.array_equal(a, b)


def test_a_restored_state_continues_bit_for_bit_with_sleepers():
    a = cluster(sleeping=True, projectile=True)
    a.run(time=0.25)
    assert a.asleep.any()  # the pile sleeps, the projectile is on its way
    state = a.state()
    b = cluster(sleeping=True, projectile=True)
    b.load_state(state)
    for sc in (a, b):
        sc.run(time=0.7)  # through the impact and the pile's falling asleep again
    assert np.array_equal(a.positions, b.positions) and np.array_equal(a.asleep, b.asleep)
    assert a.asleep.all()


def test_nobody_sleeps_while_the_container_moves():
    sc = cluster(sleeping=True)
    sc.set_container_motion((0.0, 0.0, 0.0), start=1.0, end=1.5)  # a still "shake", later on
    sc.run(time=0.9)
    assert sc.asleep.all()  # before it: the loop, not set_container_motion, must wake them at 1.0 s
    sc.run(time=0.3)
    assert not sc.asleep.any()
    sc.run(time=0.5)
    assert sc.asleep.all()


def test_changing_dt_keeps_the_sleep_time_and_a_new_removal_box_wakes_the_pile():
    sc = cluster(sleeping=True)
    steps = sc.params.sleep_steps
    sc.dt = DT / 2
    assert sc.params.sleep_steps == 2 * steps
    sc.run(time=1.0)
    assert sc.asleep.all()
    sc.set_removal_box(-1.0, 1.0, -1.0, 1.0)
    assert not sc.asleep.any()


def test_sleeping_refusals():
    sc = Scene(dt=DT, gravity=(0, 0, -9.81), contact=ContactLaw.from_restitution(mass=MASS, kn=1e4, e_n=0.5, mu=0.5),
               energy_balance=True)
    with pytest.raises(ValueError, match="energy balance"):
        sc.set_sleeping(True)
    with pytest.raises(ConfigError, match="wake_imbalance"):
        RunConfig.build(sleeping=True, sleep_imbalance=1e-3, wake_imbalance=1e-4)
    with pytest.raises(ConfigError, match="energy_balance"):
        RunConfig.build(sleeping=True, energy_balance=True)
    with pytest.raises(ConfigError, match="sleep_speed"):
        RunConfig.build(sleep_speed=0.0)
    with pytest.raises(ConfigError, match="rest_kinetic_energy"):  # sleepers would count as at rest too soon
        RunConfig.build(sleeping=True, adaptive_interval=True, sleep_speed=1e-8)
    RunConfig.build(sleeping=True, sleep_speed=1e-8)  # the fixed interval has no rest test


def test_a_run_with_sleeping_records_it_and_integrates_less(tmp_path):
    base = dict(scale=1, seed=3, adaptive_interval=True, max_extractions=3)
    rows = {}
    for sleeping in (False, True):
        cfg = RunConfig.build(**base, sleeping=sleeping)
        result = Experiment(cfg).run(tmp_path / str(sleeping))
        rows[sleeping] = result.rows
        assert result.summary["protocol"] == ("adaptive+sleeping" if sleeping else "adaptive")
    plain, sleepy = rows[False], rows[True]
    assert sleepy[0]["sphere_steps"] == plain[0]["sphere_steps"]  # the stages never sleep
    assert max(r["N_asleep"] for r in sleepy) > 0 and all(r["N_asleep"] == 0 for r in plain)
    work = [r["sphere_steps"] - sleepy[0]["sphere_steps"] for r in (plain[-1], sleepy[-1])]
    assert work[1] < 0.8 * work[0]
    # the first extraction's rearrangement is the same (z to 1e-3: where the paired studies' runs
    # agree before their first avalanche-like rearrangement, benchmarks/adaptive_equivalence.py)
    assert abs(sleepy[1]["z_mean"] - plain[1]["z_mean"]) < 1e-3


def test_a_sleeping_run_resumes_bit_for_bit(tmp_path):
    from test_restart import FAST, Stop, _same_run, crash_in_interval

    values = dict(FAST, adaptive_interval=True, sleeping=True)
    ref = tmp_path / "ref"
    run_experiment(RunConfig.build(**values), ref)
    rows = Run(ref).table
    assert rows["N_asleep"].max() > 0  # spheres did sleep before the cut
    out = tmp_path / "cut"
    with pytest.raises(Stop):
        Experiment(RunConfig.build(**values)).run(out, progress=crash_in_interval(3, 0.0))  # at its first progress tick
    state, meta, _, _ = read_checkpoint(out)
    assert meta["n"] == 2 and state["sleep.asleep"].any()  # the checkpoint holds sleeping spheres
    Experiment.resume(out).run(out)
    _same_run(ref, out)


def test_the_run_name_and_the_estimate_know_sleeping():
    from tiltdem.sweeps.estimate import SLEEPING_WALL, run_particle_steps, stage_particle_steps

    plain = RunConfig.build(scale=2, adaptive_interval=True)
    sleepy = RunConfig.build(scale=2, adaptive_interval=True, sleeping=True)
    assert sleepy.run_name() == plain.run_name() + "-sleeping"
    assert sleepy.config_hash() != plain.config_hash()
    ratio = (run_particle_steps(sleepy) - stage_particle_steps(sleepy)) / (
        run_particle_steps(plain) - stage_particle_steps(plain))
    assert ratio == pytest.approx(SLEEPING_WALL[372]) and 0 < ratio < 1
