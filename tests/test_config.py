"""The config's sections, its identity (what changes the results), its units, and the engine fingerprint."""

from __future__ import annotations

import json
import re
import tomllib
from pathlib import Path

import h5py
import numpy as np
import pytest

import tiltdem
from tiltdem.config import RESULT_FIELDS, SECTIONS, RunConfig, changes_results, fields_in, run_table, section_of
from tiltdem.errors import ConfigError
from tiltdem.measure.contacts import scene_fields
from tiltdem.numerics import engine_fingerprint, kernel_digest
from tiltdem.protocol.experiment import Experiment
from tiltdem.sweeps.keys import key_of_config, run_key

NOT_RESULTS = {"threads", "checkpoint_every", "snapshot_every", "snapshots_before_avalanche", "frame_interval",
               "collapse_intervals"}


def _toml(tmp_path, text: str):
    path = tmp_path / "run.toml"
    path.write_text(text)
    return path


# ---------------------------------------------------------------- sections, flags and units
@pytest.mark.unit
def test_every_field_has_a_section_a_result_flag_and_a_unit():
    for name, field in RunConfig.model_fields.items():
        assert section_of(name) in SECTIONS, name
        assert isinstance(changes_results(name), bool), name
        assert re.search(r"\[[^\[\]]+\]$", field.description), f"{name}: the description must end with [unit]"
    assert sum(len(fields_in(s)) for s in SECTIONS) == len(RunConfig.model_fields)
    assert set(RunConfig.model_fields) - set(RESULT_FIELDS) == NOT_RESULTS
    assert {"threads", "energy_balance", "checkpoint_every", "trace_interval"} <= set(fields_in("output"))
    assert {"dt", "skin", "vmax"} == set(fields_in("numerics"))


@pytest.mark.unit
def test_every_length_is_in_diameters_but_the_diameter():
    in_metres = [n for n, f in RunConfig.model_fields.items() if f.description.endswith("[m]")]
    assert in_metres == ["diameter"]
    for name in ("fence_height", "fence_thickness", "fence_gap", "lattice_gap", "skin", "contact_threshold"):
        assert RunConfig.model_fields[name].description.endswith("[d]"), name


# ---------------------------------------------------------------- the identity
@pytest.mark.unit
def test_the_hash_ignores_threads_and_output_cadences_but_not_results():
    base = RunConfig()
    for same in ({"threads": 2}, {"checkpoint_every": 1}, {"snapshot_every": 3}, {"frame_interval": 0.5},
                 {"collapse_intervals": 0}, {"snapshots_before_avalanche": 0}):
        assert RunConfig(**same).config_hash() == base.config_hash(), same
    for other in ({"theta": 21.0}, {"seed": 2}, {"dt": 2e-5}, {"skin": 0.2}, {"energy_balance": True},
                  {"trace_interval": 0.02}, {"contact_threshold": 1e-3}):
        assert RunConfig(**other).config_hash() != base.config_hash(), other
    # defaults-insensitive: a default given explicitly is the same run; one hash everywhere
    assert RunConfig(theta=20.0, mu=0.7).config_hash() == base.config_hash()
    cfg = RunConfig(theta=25.0, threads=2)
    assert run_key(cfg) == cfg.config_hash() == RunConfig(theta=25.0).config_hash()
    assert key_of_config(cfg.model_dump(mode="json")) == cfg.config_hash()
    assert cfg.result_differences(RunConfig(theta=26.0, threads=1)) == ["theta"]


# ---------------------------------------------------------------- TOML sections
@pytest.mark.unit
def test_a_sectioned_toml_loads(tmp_path):
    cfg = RunConfig.from_toml(_toml(tmp_path, "seed = 4\n[physics]\ntheta = 22.0\nmu = 0.6\n[protocol]\ninterval = 2.0\n"
                                              "contact_threshold = 0.01\n[numerics]\ndt = 2e-5\n[output]\nthreads = 2\n"
                                              "[run]\nscale = 2\n"))
    assert (cfg.seed, cfg.theta, cfg.mu, cfg.interval, cfg.dt, cfg.threads, cfg.scale) == (4, 22.0, 0.6, 2.0, 2e-5, 2, 2)
    assert cfg.contact_threshold == 0.01


@pytest.mark.unit
@pytest.mark.parametrize("text,parameter,message", [
    ("[physics]\nthreads = 2\n", "threads", "belongs under [output], not [physics] in"),
    ("[numerics]\ntheta = 22\n", "theta", "belongs under [physics], not [numerics] in"),
    ("theta = 22\n[physics]\ntheta = 25\n", "theta", "given both at top level and under [physics] in"),
    ("[run]\ndt = 2e-5\n[numerics]\ndt = 3e-5\n", "dt", "given both under [run] and under [numerics] in"),
    ("physics = 3\n", "config", "`physics` must be a table"),
    ("[physics]\ntilt = 20\n", "tilt", "unknown parameter"),
    ("[execution]\nthreads = 2\n", "config", "unknown table(s) [execution]"),
])
def test_a_misplaced_or_repeated_key_is_refused_with_its_name(text, parameter, message, tmp_path):
    with pytest.raises(ConfigError) as exc:
        RunConfig.from_toml(_toml(tmp_path, text))
    assert exc.value.parameter == parameter and message in str(exc.value)
    assert len(str(exc.value).splitlines()) == 1


@pytest.mark.unit
def test_run_table_merges_like_the_run_table():
    assert run_table({"seed": 2, "output": {"threads": 2}, "run": {"mu": 0.5}}) == {"seed": 2, "threads": 2, "mu": 0.5}


# ---------------------------------------------------------------- units: contact_threshold in d
def test_contact_threshold_in_diameters_gives_the_z_of_the_same_overlap_in_metres():
    """z of the settled pile with contact_threshold = 1e-6 m given as 2.5e-5 d (d = 0.04 m): the same
    as the measurement with the threshold in metres, and not the z of no threshold."""
    fast = dict(scale=1, theta=20.0, settle_time=0.3, shake_time=0.2, rest_time=0.2, max_extractions=0)
    metres = 1e-6
    exp = Experiment(RunConfig.build(**fast, contact_threshold=metres / 0.04))
    result = exp.run()
    inside = exp.protocol.inside_ids()
    z_metres, _, _ = scene_fields(exp.scene, metres)
    z_none, _, _ = scene_fields(exp.scene, 0.0)
    assert result.rows[0]["z_mean"] == float(z_metres[inside].mean())
    assert result.rows[0]["z_mean"] < float(z_none[inside].mean())  # the threshold matters here


# ---------------------------------------------------------------- versions
def test_the_engine_fingerprint_names_the_kernel_sources(tmp_path):
    pkg = Path(tiltdem.__file__).resolve().parent
    fp = engine_fingerprint()
    assert re.fullmatch(r"[0-9a-f]{12}", fp) and fp == kernel_digest(pkg)[:12]
    pyproject = Path(__file__).resolve().parents[1] / "pyproject.toml"
    assert tomllib.loads(pyproject.read_text())["project"]["version"] == tiltdem.__version__
    result = Experiment(RunConfig.build(scale=1, settle_time=0.01, shake_time=0.0, rest_time=0.0,
                                        max_extractions=0)).run(tmp_path / "r")
    assert result.summary["engine"] == fp and result.summary["version"] == tiltdem.__version__
    assert result.summary["config_hash"] == RunConfig(**result.summary["config"]).config_hash()
    with h5py.File(tmp_path / "r" / "run.h5") as h5:
        assert h5.attrs["engine"] == fp and h5.attrs["config_hash"] == result.summary["config_hash"]
    assert json.loads((tmp_path / "r" / "summary.json").read_text())["engine"] == fp
    assert np.isfinite(result.rows[0]["z_mean"])
