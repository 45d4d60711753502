"""The extraction protocol end to end on small runs: outputs, bookkeeping, determinism, regimes."""

from __future__ import annotations

import csv
import json
import math

import h5py
import numpy as np
import pytest

from tiltdem.config import RunConfig
from tiltdem.errors import NumericalInstability
from tiltdem.measure.regime import classify
from tiltdem.protocol.experiment import Experiment, run_experiment
from tiltdem.protocol.stages import STOPPED_BY

# the keys of summary.json that README.md documents ("A run writes a folder": summary.json)
README_SUMMARY_KEYS = ("N0", "theta", "scale", "mu", "fence_height", "kn", "dt", "seed", "z0", "n_c", "z_c", "r_m",
                       "n_at_r_m", "N_out_at_r_m", "regime", "stopped_by", "n_s", "n_extractions", "steps", "sim_time",
                       "wall_time", "compile_time", "version", "config", "config_hash", "status")

SHORT = dict(scale=1, settle_time=0.2, shake_time=0.2, rest_time=0.1, interval=0.25, max_extractions=4,
             snapshot_every=2)


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    result = run_experiment(RunConfig.build(**SHORT), out)
    return result, out


def test_run_folder(short_run):
    result, out = short_run
    summary = json.loads((out / "summary.json").read_text())
    for key in README_SUMMARY_KEYS:
        assert key in summary, key
    assert summary["N0"] == 90 and summary["status"] == "completed"
    # stopped by max_extractions: undecided unless one of the four intervals was an avalanche
    assert summary["regime"] in (None, "triggered", "instant")
    assert summary["stopped_by"] == ("max_extractions" if summary["regime"] is None else "avalanche")
    assert summary["stopped_by"] in STOPPED_BY
    assert summary["n_extractions"] == 4
    assert summary["steps"] == round((0.2 + 0.2 + 0.1 + 4 * 0.25) / 4e-5)
    with open(out / "extractions.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["n"]) for r in rows] == [0, 1, 2, 3, 4]
    with h5py.File(out / "run.h5") as h5:
        np.testing.assert_array_equal(h5["extractions/n"][:], [0, 1, 2, 3, 4])
        np.testing.assert_allclose(h5["extractions/z_mean"][:], [float(r["z_mean"]) for r in rows], rtol=1e-15)
        assert json.loads(h5.attrs["config"])["seed"] == 1
        snaps = sorted(h5["snapshots"])
        assert "n_00000" in snaps and "n_00002" in snaps and "n_00004" in snaps
        s0, s4 = h5["snapshots/n_00000"], h5["snapshots/n_00004"]
        assert s0["id"].shape[0] == 90 and s4["id"].shape[0] <= 86  # four spheres extracted
        assert s4["position"].shape == (s4["id"].shape[0], 3)
        assert len(h5["trace/t"]) == round(1.5 / 0.01)


def test_bookkeeping(short_run):
    result, _ = short_run
    rows = result.rows
    assert rows[0]["N_in"] == 90
    extracted = [r["extracted_id"] for r in rows[1:]]
    assert len(set(extracted)) == 4  # each sphere once
    for prev, row in zip(rows, rows[1:]):
        # N_in(n) counts the spheres inside just after extraction n, without the extracted one
        assert row["N_in"] <= prev["N_active"] - 1
        # an interval of 0.25 s at 0.5 m/s: the extracted sphere rose one diameter (0.08 s) and left,
        # and every sphere counted in N_out left the scene: the active count says so independently
        assert prev["N_active"] - row["N_active"] == 1 + row["N_out"]
    # z_mean of a row is the mean z_i of the spheres inside in that extraction's snapshot
    assert len(result.snapshots) >= 3  # n = 0 and every snapshot_every-th extraction
    for snap in result.snapshots:
        row = rows[snap["n"]]
        assert row["z_mean"] == pytest.approx(snap["z"][snap["inside"]].mean(), rel=1e-12)


def test_same_config_same_result(short_run):
    result, _ = short_run
    again = run_experiment(RunConfig.build(**SHORT))  # no run folder, hence no checkpoints
    timing = ("wall_time", "compile_time", "checkpoints", "checkpoint_time")
    strip = lambda s: {k: v for k, v in s.items() if k not in timing}  # noqa: E731
    assert strip(again.summary) == strip(result.summary)
    assert again.rows == result.rows
    other = run_experiment(RunConfig.build(**{**SHORT, "seed": 2}))
    assert [r["extracted_id"] for r in other.rows] != [r["extracted_id"] for r in result.rows]


def test_instant_avalanche_at_steep_tilt(tmp_path):
    cfg = RunConfig.build(scale=1, theta=60, settle_time=0.5, shake_time=0.0, rest_time=0.0, interval=0.5)
    result = run_experiment(cfg, tmp_path)
    s = result.summary
    assert s["regime"] == "instant" and s["n_c"] == 0 and s["r_m"] > 0.8
    assert s["n_extractions"] == 0  # stops at the end of the avalanche's interval
    with h5py.File(tmp_path / "run.h5") as h5:
        assert h5["snapshots/n_00000"].attrs["reason"] == "avalanche"


def test_a_pile_tilted_into_place_holds_where_a_released_one_goes():
    """``tilt_time``: the plane tilts from 0 to theta during the settle. At W = 8 d, 27 deg, the
    lattice released at its angle (the paper's protocol) loses every sphere in the stages, while the
    same lattice tilted into place over the whole settle (1 s) keeps every one: the instant limit is
    the release's impact (docs/results.md, Figure 6; results/instant_boundary.md). Exact counts:
    the stages draw no random number. The plane ends exactly at theta (g the same floats), and
    the initial state's key names the tilt (a tilted pile never shares a released one's state)."""
    from tiltdem.config import stage_values
    from tiltdem.protocol.initial_states import initial_state_key
    released = RunConfig.build(scale=1, theta=27.0, max_extractions=0)
    tilted = RunConfig.build(scale=1, theta=27.0, max_extractions=0, tilt_time=1.0)
    assert run_experiment(released).summary["N_out0"] == 90
    exp = Experiment(tilted)
    result = exp.run()
    assert result.summary["N_out0"] == 0 and result.summary["regime"] is None
    assert tuple(exp.scene.params.gravity) == tilted.gravity_vector()
    odd = Experiment(RunConfig.build(scale=1, theta=20.0, max_extractions=0, settle_time=0.2, shake_time=0.0,
                                     rest_time=0.0, tilt_time=0.105))  # not a whole number of trace samples
    odd.run()
    assert tuple(odd.scene.params.gravity) == odd.cfg.gravity_vector()
    assert "tilt_time" not in stage_values(released) and stage_values(tilted)["tilt_time"] == 1.0
    assert initial_state_key(tilted) != initial_state_key(released)
    with pytest.raises(ValueError, match="tilt_time = 2 s must be <= settle_time = 1 s"):
        RunConfig.build(scale=1, tilt_time=2.0)


@pytest.mark.unit
def test_classify_rules():
    # the worked example of experiment.md: z(68) = 4.297, r(69) = 0.50, r(70) = 1.0
    n = list(range(71))
    n_in = [846 - k for k in n]
    n_out = [0] * 69 + [392, 777 - 392]
    n_in[69], n_in[70] = 777, 777 - 392
    z = [5.2] * 68 + [4.297, 3.0, 0.5]
    out = classify(n, n_in, n_out, z)
    assert (out.regime, out.n_c, out.n_s, out.z_c) == ("triggered", 70, 69, 4.297)
    assert classify([0, 1], [10, 9], [0, 1], [5, 5]).regime == "none"
    assert classify([0], [10], [9], [1.0], z_settle=5.1).z_c == 5.1


def test_instability_stops_with_a_diagnostic(tmp_path):
    # kn = 1e9 with dt at the limit of kn = 1e4 cannot be built: refused up front
    with pytest.raises(Exception, match="dt"):
        RunConfig.build(kn=1e9, dt=4e-5)
    # a scene that does blow up (time step far beyond stability, bypassing the config check)
    exp = Experiment(RunConfig.build(scale=1, settle_time=0.5))
    exp.scene.dt = 2e-3
    with pytest.raises(NumericalInstability, match="sphere"):
        exp.run(tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "failed" and "instability" in summary["error"]


def test_migration_ratio_never_exceeds_one(tmp_path):
    # a steep, fast collapse: many spheres sit in the margin outside the fence when it is counted
    cfg = RunConfig.build(scale=2, theta=45, settle_time=0.3, shake_time=0.0, rest_time=0.0, interval=0.5)
    rows = run_experiment(cfg).rows
    assert all(0.0 <= r["r"] <= 1.0 for r in rows)
    assert sum(r["N_out"] for r in rows) > 100


def test_collapse_during_settling_has_no_z_c():
    # at 35 deg the 90-sphere pile leaves during the settling itself: no state before the onset
    s = run_experiment(RunConfig.build(scale=1, theta=35, settle_time=1.0, shake_time=0.0, rest_time=0.0)).summary
    assert s["regime"] == "instant" and s["z_c"] is None
    assert s["z0"] is None or math.isnan(s["z0"]) or s["z0"] < 1.0
