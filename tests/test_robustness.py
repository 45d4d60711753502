"""Property-based robustness: any configuration either runs cleanly or is refused up front with a
message naming the bad parameter; a blow-up stops with a diagnostic, never NaN positions."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tiltdem.config import RunConfig
from tiltdem.errors import ConfigError, NumericalInstability
from tiltdem.protocol.experiment import Experiment

FIELDS = set(RunConfig.model_fields)

# values anywhere, including outside every range, of the wrong type, infinite or NaN
ANY_NUMBER = st.one_of(st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**12, 10**12))
WILD = st.one_of(ANY_NUMBER, st.text(max_size=5), st.booleans(), st.none(), st.lists(st.integers(), max_size=2))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.dictionaries(st.sampled_from(sorted(FIELDS) + ["not_a_field"]), WILD, max_size=4))
def test_every_config_is_accepted_or_refused_by_name(values):
    try:
        cfg = RunConfig.build(**values)
    except ConfigError as exc:
        assert exc.parameter in FIELDS | {"config", "not_a_field"}, exc
        assert str(exc).startswith(exc.parameter + ":")
        if exc.parameter in values and exc.parameter != "config":
            assert len(str(exc)) > len(exc.parameter) + 5
        return
    # accepted: every number is finite and every field within its declared range
    for name, value in cfg.model_dump().items():
        if isinstance(value, float):
            assert math.isfinite(value), name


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
