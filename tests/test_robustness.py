"""Property-based robustness: any configuration either runs cleanly, with results inside their
real ranges, or is refused up front with a message naming the bad parameter; a blow-up stops with a
diagnostic, never NaN positions. And the coordination of a settled pile within what its lattice
allows."""

from __future__ import annotations

import math
import typing

import annotated_types as at
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tiltdem.config import RunConfig
from tiltdem.errors import ConfigError, NumericalInstability
from tiltdem.geometry.lattice import lattice_and_fence
from tiltdem.model import PHI_HE
from tiltdem.protocol.experiment import Experiment

FIELDS = set(RunConfig.model_fields)

# values anywhere, including outside every range, of the wrong type, infinite or NaN
ANY_NUMBER = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**12, 10**12))
WILD = st.one_of(ANY_NUMBER, st.text(max_size=5), st.booleans(), st.none(), st.lists(st.integers(), max_size=2))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(sorted(FIELDS) + ["not_a_field"]), WILD, max_size=4))
@pytest.mark.unit
def test_every_config_is_accepted_or_refused_by_name(values):
    try:
        cfg = RunConfig.build(**values)
    except ConfigError as exc:
        assert exc.parameter in FIELDS | {"config", "not_a_field"}, exc
        assert str(exc).startswith(exc.parameter + ":")
        if exc.parameter in values and exc.parameter != "config":
            assert len(str(exc)) > len(exc.parameter) + 5
        return
    # accepted: every number is finite and every field within its declared range (the Field's
    # bounds, the Literal's values), the time step below the stability limit, the speeds below vmax
    for name, value in cfg.model_dump().items():
        field = RunConfig.model_fields[name]
        if isinstance(value, float):
            assert math.isfinite(value), name
        if typing.get_origin(field.annotation) is typing.Literal:
            assert value in typing.get_args(field.annotation), name
        if value is None or isinstance(value, (bool, str, tuple)):
            continue
        for bound in field.metadata:
            if isinstance(bound, at.Ge):
                assert value >= bound.ge, (name, value, bound)
            elif isinstance(bound, at.Gt):
                assert value > bound.gt, (name, value, bound)
            elif isinstance(bound, at.Le):
                assert value <= bound.le, (name, value, bound)
            elif isinstance(bound, at.Lt):
                assert value < bound.lt, (name, value, bound)
    assert cfg.dt <= cfg.contact_law().max_stable_dt()
    assert cfg.extraction_speed < cfg.vmax and cfg.shake_velocity < cfg.vmax


# accepted configurations that run quickly: short stages, one or two extractions, 90 spheres
SMALL = st.fixed_dictionaries({
    "theta": st.floats(1.0, 89.0),
    "mu": st.floats(0.0, 2.0),
    "fence_height": st.floats(0.01, 1.0),
    "kn": st.floats(2e3, 5e4),
    "restitution": st.floats(0.05, 1.0),
    "tangential_restitution": st.floats(0.05, 1.0),
    "kt_ratio": st.floats(0.05, 2.0),
    "dt_fraction": st.floats(0.05, 1.5),
    "lattice_gap": st.floats(0.0, 0.05),
    "seed": st.integers(0, 2**63 - 1),
    "wall_mass": st.sampled_from(["rigid", "yade"]),
    "normal_damping": st.sampled_from(["clamped_exact", "classic"]),
    "adaptive_interval": st.booleans(),
    "vmax": st.floats(0.01, 100.0),
})


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(SMALL)
def test_accepted_configs_run_or_stop_with_a_diagnostic(params):
    fraction = params.pop("dt_fraction")
    base = dict(scale=1, settle_time=0.03, shake_time=0.02, rest_time=0.01, interval=0.06, rest_min_time=0.02,
                rest_window=0.02, max_extractions=2, shake_velocity=min(0.1, 0.5 * params["vmax"]),
                extraction_speed=min(0.5, 0.5 * params["vmax"]), checkpoint_every=0, **params)
    probe = RunConfig.build(**base)
    dt_max = probe.contact_law().max_stable_dt()
    try:
        cfg = RunConfig.build(**{**base, "dt": fraction * dt_max})
    except ConfigError as exc:  # dt above the stability limit: refused up front, by name
        assert fraction > 1.0 and exc.parameter == "dt"
        return
    exp = Experiment(cfg)
    try:
        result = exp.run()
    except NumericalInstability as exc:  # a clean stop: which sphere, which step, finite state kept
        assert exc.sphere >= 0 and exc.step >= 0 and "sphere" in str(exc)
        return
    assert result.summary["status"] == "completed"
    assert np.all(np.isfinite(exp.scene.pos[exp.scene.active == 1]))
    for row in result.rows:
        for key in ("t", "r", "E_elastic", "E_kinetic", "F_floor", "F_fence"):
            assert math.isfinite(row[key]), key
        assert math.isfinite(row["z_mean"]) or row["N_in"] == 0 or not exp.protocol.inside_ids().size
        assert row["E_elastic"] >= 0.0 and row["E_kinetic"] >= 0.0
    assert_bookkeeping(exp, result.rows)
    assert_packing(exp)


def assert_bookkeeping(exp: Experiment, rows: list[dict]) -> None:
    """The counts of a run's table, exactly. N_in(0) = N0; N_in(n) counts the spheres left just after
    extraction n, so it is N_in(n - 1) less the extracted sphere and the N_out(n - 1) that migrated in
    the interval before (N_out(0): in the whole initial stage); hence N_in falls by at least one per
    extraction. N_out(n) <= N_in(n) (only counted spheres can migrate), r = N_out / N_in in [0, 1],
    and at the end of interval n the scene holds N_in(n) - N_out(n) spheres, plus the extracted ones
    that have not yet risen out (at most n; at the end, exactly the imposed spheres still there)."""
    n0 = exp.scene.n_spheres
    assert rows[0]["N_in"] == n0 and rows[0]["n"] == 0 and rows[0]["N_active"] == n0 - rows[0]["N_out"]
    for prev, row in zip(rows, rows[1:]):
        assert row["n"] == prev["n"] + 1
        assert row["N_in"] == prev["N_in"] - 1 - prev["N_out"], (prev, row)
        assert 0 <= row["N_active"] - (row["N_in"] - row["N_out"]) <= row["n"], row
    for row in rows:
        assert 0 <= row["N_out"] <= row["N_in"] <= n0
        assert 0.0 <= row["r"] <= 1.0
        assert row["r"] == (row["N_out"] / row["N_in"] if row["N_in"] else 0.0)
    assert sum(r["N_out"] for r in rows) + rows[-1]["n"] <= n0
    last, sc = rows[-1], exp.scene
    rising = int(((sc.active == 1) & (sc.imposed == 1)).sum())
    assert last["N_active"] - (last["N_in"] - last["N_out"]) == rising


# the deepest overlap these short runs can make, as a fraction of d: the fastest a sphere gets is a
# slide down the slope for the stages' 0.18 s (1.8 m/s), whose head-on impact on the fence at the
# softest kn (2e3 N/m, m_eff = m) overlaps v sqrt(m_eff / kn) = 5.4 % of d; twice that for a column
# of spheres arriving behind it (measured over 150 random configs: at most 1 %). A sphere passing
# through another or through the floor would overlap by about d.
MAX_OVERLAP = 0.11


def assert_packing(exp: Experiment) -> None:
    """Where the spheres left in the scene can be. Inside the removal box (one d beyond the fence:
    a sphere leaving it is removed at once), above the floor and apart from each other by no more
    than MAX_OVERLAP; and the spheres whose centres lie within the fence's footprint (an Lx by Ly
    rectangle) pack no denser than the hexagonal packing: discs of diameter s (their smallest
    in-plane centre distance) do not overlap and lie within the footprint widened by s/2, a convex
    polygon of four sides, which such discs fill to at most phi_HE = pi / (2 sqrt 3) (L. Fejes
    Toth's bound for discs in a convex polygon of at most six sides)."""
    sc, fence, d = exp.scene, exp.protocol.fence, exp.cfg.diameter
    pos = sc.pos[sc.active == 1]
    assert np.all(pos[:, 0] >= fence.x_min - d) and np.all(pos[:, 0] <= fence.x_max + d)
    assert np.all(pos[:, 1] >= fence.y_min - d) and np.all(pos[:, 1] <= fence.y_max + d)
    assert np.all(pos[:, 2] >= (0.5 - MAX_OVERLAP) * d)
    if len(pos) > 1:
        dist = np.linalg.norm(pos[:, None] - pos[None], axis=2)[np.triu_indices(len(pos), 1)]
        assert dist.min() >= (1.0 - MAX_OVERLAP) * d
    inside = pos[fence.inside(pos)]
    if len(inside) > 1:
        xy = inside[:, :2]
        s = np.linalg.norm(xy[:, None] - xy[None], axis=2)[np.triu_indices(len(xy), 1)].min()
        lx, ly = fence.x_max - fence.x_min, fence.y_max - fence.y_min
        assert len(xy) * math.pi * s * s / 4.0 <= PHI_HE * (lx + s) * (ly + s)


def lattice_coordination(cfg: RunConfig) -> tuple[np.ndarray, int]:
    """Per sphere of the perfect lattice (ids in lattice order): touching neighbours plus the fence
    plates it touches (centre within R of the plate's box); and the size of the downhill row."""
    lattice, fence = lattice_and_fence(cfg)
    d, r = cfg.diameter, cfg.radius
    dist = np.linalg.norm(lattice[:, None] - lattice[None], axis=2)
    z = ((dist > 0) & (dist <= d * (1 + 1e-9))).sum(axis=1)
    for lo, hi in fence.plates():
        z += np.linalg.norm(lattice - np.clip(lattice, lo, hi), axis=1) <= r * (1 + 1e-9)
    return z, int((lattice[:, 1] == lattice[:, 1].min()).sum())


def test_a_settled_pile_has_the_coordination_its_lattice_allows():
    """The 90-sphere pile of the paper's protocol (theta = 20 deg, settle, shake, rest: 4 s) at n = 0.

    Upper bound: settling opens contacts of the perfect lattice, it cannot make new ones (a sphere
    would need to move by d/2 to meet a sphere or plate it does not touch in the lattice, and none
    migrates), so each sphere's z_i is at most its lattice coordination and z0 at most the lattice's
    mean, 5.456 (464 neighbour contacts and 27 with the fence, over 90). Lower bound: at rest on a
    slope, without rolling resistance, every sphere leans on at least one sphere or plate on its
    downhill side, so z_i >= 1, and each of the N - P spheres above the downhill row (P spheres,
    which may lean on the plate alone) has a sphere-sphere contact counted twice:
    z0 >= (2 (N - P) + P) / N = 1.91. Our build gives 4.73 (benchmarks/results)."""
    cfg = RunConfig.build(scale=1, max_extractions=0)
    exp = Experiment(cfg)
    result = exp.run()
    assert_bookkeeping(exp, result.rows)
    assert_packing(exp)
    row = result.rows[0]
    assert row["N_out"] == 0
    snap = result.snapshots[0]
    inside = snap["inside"]
    assert inside.all()  # nothing has slid out of the footprint either
    z_lattice, downhill = lattice_coordination(cfg)
    z = snap["z"]
    n = len(z)
    assert np.all(z >= 1) and np.all(z <= z_lattice[snap["id"]])
    assert (2 * (n - downhill) + downhill) / n <= row["z_mean"] <= z_lattice.mean()
    assert z_lattice.mean() == 491 / 90
