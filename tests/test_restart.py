"""Exact restarts from checkpoints, and the adaptive interval."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from tiltdem.cli import main
from tiltdem.config import RunConfig
from tiltdem.errors import ConfigError
from tiltdem.protocol.experiment import Experiment, run_experiment
from tiltdem.storage.checkpoint import CheckpointError, read_checkpoint

# 90 spheres at 26 deg, 1 s intervals: avalanche at n_c = 6 after ~10 s simulated
FAST = dict(scale=1, theta=26.0, settle_time=0.5, shake_time=0.5, rest_time=0.3, interval=1.0, seed=1,
            max_extractions=30, checkpoint_every=1)


class Stop(Exception):
    pass


def crash_in_interval(n: int, after: float):
    """A progress callback that raises Stop during the interval of extraction n, once t > after [s]."""
    def crash(info):
        if info["n"] == n and info["stage"] == "extract" and info["t"] > after:
            raise Stop()
    return crash


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    result = run_experiment(RunConfig.build(**FAST), out)
    return out, result


def _same_run(a, b, frames: bool = True) -> None:
    """Two run folders hold the same results, bit for bit (wall time and resume count aside; the
    config only in the fields that change the results); ``frames``: and the same collapse frames."""
    sa, sb = (json.loads((f / "summary.json").read_text()) for f in (a, b))
    for key in sa:
        if key not in ("wall_time", "compile_time", "resumes", "checkpoints", "checkpoint_time", "config"):
            assert sa[key] == sb[key], key
    assert RunConfig(**sa["config"]).result_differences(RunConfig(**sb["config"])) == []
    assert (a / "extractions.csv").read_text() == (b / "extractions.csv").read_text()
    with h5py.File(a / "run.h5") as ha, h5py.File(b / "run.h5") as hb:
        assert sorted(ha["snapshots"]) == sorted(hb["snapshots"])
        for name in ha["snapshots"]:
            for key in ("id", "position", "velocity", "spin", "z", "E", "force", "torque", "contacts/fn",
                        "contacts/id2", "contacts/sliding"):
                np.testing.assert_array_equal(ha["snapshots"][name][key][()], hb["snapshots"][name][key][()])
        assert sorted(ha["frames"]) == sorted(hb["frames"]) or not frames
        for name in ha["frames"] if frames else ():
            for key in ("position", "force", "contacts/ft"):
                np.testing.assert_array_equal(ha["frames"][name][key][()], hb["frames"][name][key][()])
        for key in ("t", "E_kinetic", "N_active"):
            np.testing.assert_array_equal(ha["trace"][key][()], hb["trace"][key][()])


def test_resume_after_a_crash_mid_interval_is_bit_identical(reference, tmp_path):
    ref_folder, ref = reference
    assert ref.summary["regime"] == "triggered" and ref.summary["n_c"] >= 4
    assert not (ref_folder / "checkpoint.npz").exists()  # a finished run keeps no checkpoint
    out = tmp_path / "cut"

    with pytest.raises(Stop):
        Experiment(RunConfig.build(**FAST)).run(out, progress=crash_in_interval(3, 3.9))
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"
    _, meta, _, _ = read_checkpoint(out)
    assert meta["n"] == 2
    resumed = Experiment.resume(out)
    resumed.run(out)
    _same_run(ref_folder, out)
    assert json.loads((out / "summary.json").read_text())["resumes"] == 1


def test_resume_after_sigkill_through_the_cli(reference, tmp_path):
    ref_folder, _ = reference
    cfg = tmp_path / "fast.toml"
    cfg.write_text("\n".join(f"{k} = {json.dumps(v)}" for k, v in FAST.items()) + "\n")
    out = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-m", "tiltdem", "run", str(cfg), "--out", str(out), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 180
    while time.time() < deadline:  # kill it once a checkpoint past extraction 2 exists
        try:
            if (out / "checkpoint.npz").exists() and read_checkpoint(out)[1]["n"] >= 2:
                break
        except CheckpointError:
            pass
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "summary.json").exists()
    assert main(["run", "--resume", str(out), "--quiet"]) == 0
    _same_run(ref_folder, out)


def test_resume_on_two_threads_through_the_cli_is_bit_identical(reference, tmp_path):
    """threads does not change the results: --resume accepts another value, the rest of the run
    uses it, and the folder ends as the uninterrupted one-thread run's, bit for bit."""
    ref_folder, _ = reference
    out = tmp_path / "cut"
    with pytest.raises(Stop):
        Experiment(RunConfig.build(**FAST)).run(out, progress=crash_in_interval(3, 3.9))
    assert main(["run", "--resume", str(out), "--threads", "2", "--quiet"]) == 0
    _same_run(ref_folder, out)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["threads"] == 2 and summary["resumes"] == 1
    with h5py.File(out / "run.h5") as h5:
        assert json.loads(h5.attrs["config"])["threads"] == 2 and h5.attrs["engine"] == summary["engine"]
    assert "threads = 2 (was 1)" in (out / "run.log").read_text()


def test_resume_with_other_output_cadences(reference, tmp_path):
    """A resume may change what run.h5 stores (here five times fewer, longer chunks between the
    loop's returns to Python): the same table, trace and final snapshot as the uninterrupted run."""
    ref_folder, _ = reference
    out = tmp_path / "cut"
    with pytest.raises(Stop):
        Experiment(RunConfig.build(**FAST)).run(out, progress=crash_in_interval(3, 3.9))
    cadences = {"frame_interval": 0.5, "collapse_intervals": 1, "checkpoint_every": 2}
    Experiment.resume(out, overrides=cadences).run(out)
    _same_run(ref_folder, out, frames=False)
    with h5py.File(out / "run.h5") as h5:
        assert len(h5["frames"]) > 0 and json.loads(h5.attrs["config"])["frame_interval"] == 0.5


def test_resume_refusals(reference, tmp_path, capsys, monkeypatch):
    ref_folder, _ = reference
    assert main(["run", "--resume", str(ref_folder)]) == 2
    assert "completed run" in capsys.readouterr().err
    out = tmp_path / "cut"

    with pytest.raises(Stop):
        Experiment(RunConfig.build(**FAST)).run(out, progress=crash_in_interval(2, 3.0))
    assert main(["run", "--resume", str(out), "--theta", "25", "--threads", "2", "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "another config (differs in: theta, which change the results)" in err  # threads may change
    with pytest.raises(CheckpointError, match=r"differs in: energy_balance, trace_interval, which change the results"):
        Experiment.resume(out, overrides=dict(energy_balance=True, trace_interval=0.02, frame_interval=0.2))
    import tiltdem.protocol.runfolder as R

    monkeypatch.setattr(R, "engine_fingerprint", lambda: "0123456789ab")
    with pytest.raises(CheckpointError) as exc:
        Experiment.resume(out)
    message = str(exc.value)
    assert "\n" not in message and "this is engine 0123456789ab" in message
    assert f"written by engine {read_checkpoint(out)[1]['engine']} (tiltdem {R.__version__})" in message
    monkeypatch.undo()
    monkeypatch.setattr(R, "__version__", "9.9.9")  # another version, the same engine: resumable
    Experiment.resume(out)
    monkeypatch.undo()
    (out / "checkpoint.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(CheckpointError, match="damaged"):
        Experiment.resume(out)
    assert main(["run", "--resume", str(tmp_path / "none")]) == 2


def test_resume_survives_a_damaged_run_file(reference, tmp_path):
    ref_folder, _ = reference
    out = tmp_path / "cut"

    with pytest.raises(Stop):
        Experiment(RunConfig.build(**FAST)).run(out, progress=crash_in_interval(3, 3.9))
    (out / "run.h5").write_bytes(b"half an HDF5 file")
    Experiment.resume(out).run(out)
    assert (out / "run.h5.damaged").exists()
    assert (out / "extractions.csv").read_text() == (ref_folder / "extractions.csv").read_text()


def test_adaptive_interval(tmp_path):
    cfg = RunConfig.build(**{**FAST, "interval": 3.0, "checkpoint_every": 0}, adaptive_interval=True)
    exp = Experiment(cfg)
    result = exp.run(tmp_path / "a")
    t = np.array([r["t"] for r in result.rows])
    gaps = np.diff(t)
    # every interval lies between the earliest it can end (rest_min_time, and the window counted from
    # the first check) and the cap, on the grid of the checks; the intervals before the avalanche's
    # end well before the cap (this pile is below 1e-8 m/s within 0.1-0.3 s of an extraction)
    earliest = max(cfg.rest_min_time, cfg.rest_check_every + cfg.rest_window)
    assert np.all(gaps >= earliest - 1e-9) and np.all(gaps <= cfg.interval + 1e-9)
    checks = gaps / cfg.rest_check_every
    assert np.allclose(checks, np.round(checks), atol=1e-6)
    assert np.all(gaps[:-1] < 0.5 * cfg.interval)
    assert result.summary["protocol"] == "adaptive" and result.summary["regime"] == "triggered"
    # the same stages before the first extraction: the same pile as the fixed protocol's
    fixed = Experiment(RunConfig.build(**{**FAST, "interval": 3.0, "checkpoint_every": 0, "max_extractions": 0}))
    fixed_result = fixed.run()
    assert fixed_result.summary["protocol"] == "fixed"
    assert result.summary["z0"] == fixed_result.summary["z0"]
    assert result.summary["sim_time"] < 1.3 + 0.5 * 3.0 * result.summary["n_extractions"]


@pytest.mark.unit
def test_adaptive_needs_room_under_its_cap():
    with pytest.raises(ConfigError, match="rest_min_time"):
        RunConfig.build(adaptive_interval=True, interval=0.6, rest_min_time=0.5, rest_window=0.3)
    RunConfig.build(adaptive_interval=False, interval=0.6, rest_min_time=0.5, rest_window=0.3)


def test_cli_interval_adaptive(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "--interval", "adaptive", "--max-extractions", "2", "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["protocol"] == "adaptive" and summary["config"]["adaptive_interval"] is True
    with pytest.raises(SystemExit) as stop:
        main(["run", "--interval", "soon", "--quiet"])
    assert stop.value.code == 2
    assert "interval must be a number or 'adaptive'" in capsys.readouterr().err


def test_resume_after_an_avalanche_keeps_its_frames(tmp_path):
    """With stop_after_avalanche = false the run goes on after an avalanche, whose frames were
    written before the next checkpoint: a resume from that checkpoint keeps them (it deleted every
    frame) and the folder ends as the uninterrupted run's, bit for bit. A threshold of 0.3 makes the
    first slide (29 of 85 spheres, extraction 5) an avalanche that leaves a pile to go on with."""
    cfg = dict(FAST, stop_after_avalanche=False, avalanche_threshold=0.3)
    ref = tmp_path / "ref"
    result = run_experiment(RunConfig.build(**cfg), ref)
    n_c = result.summary["n_c"]
    assert n_c is not None and result.summary["n_extractions"] > n_c
    out = tmp_path / "cut"
    t_next = 0.5 + 0.5 + 0.3 + n_c * 1.0  # the start of interval n_c + 1
    with pytest.raises(Stop):
        Experiment(RunConfig.build(**cfg)).run(out, progress=crash_in_interval(n_c + 1, t_next + 0.3))
    with h5py.File(out / "run.h5") as h5:
        assert len(h5["frames"]) > 0  # the avalanche's frames were written before the crash
    Experiment.resume(out).run(out)
    _same_run(ref, out)


@pytest.mark.unit
def test_a_checkpoint_of_another_format_is_refused_as_such(tmp_path):
    """An old checkpoint gets the format message, not "damaged checkpoint (CheckpointError: ...)"
    (CheckpointError is a ValueError, which the damaged-file handler caught too)."""
    from tiltdem.storage.checkpoint import CheckpointError, read_checkpoint, read_checkpoint_meta

    np.savez(tmp_path / "checkpoint.npz", meta=np.array(json.dumps({"format": 2})))
    for read in (read_checkpoint, read_checkpoint_meta):
        with pytest.raises(CheckpointError, match="checkpoint format 2, this tiltdem reads") as err:
            read(tmp_path)
        assert "damaged" not in str(err.value)
