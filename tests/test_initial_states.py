"""Shared initial states: a run started from a stored initial state gives the same bits as one that
computed its stages itself (protocol.initial_states)."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from tiltdem.cli import main
from tiltdem.config import AFTER_STAGE_FIELDS, STAGE_FIELDS, RunConfig
from tiltdem.errors import ConfigError
from tiltdem.protocol.experiment import Experiment, run_experiment
from tiltdem.protocol.initial_states import InitialStates, initial_state_key
from tiltdem.storage.checkpoint import read_checkpoint, read_checkpoint_meta
from tiltdem.storage.output import run_file_contents

# 90 spheres at 26 deg, short stages, 1 s intervals: an avalanche after a few extractions
FAST = dict(scale=1, theta=26.0, settle_time=0.5, shake_time=0.5, rest_time=0.3, interval=1.0, max_extractions=30,
            checkpoint_every=2)
TIMES = ("wall_time", "compile_time", "checkpoints", "checkpoint_time", "initial_state")


def assert_same_folders(a, b, skip: tuple[str, ...] = ()) -> None:
    """Two run folders hold the same results, bit for bit: every dataset and attribute of run.h5,
    extractions.csv, and every field of the summary but times and the initial state's origin."""
    da, db = run_file_contents(a / "run.h5"), run_file_contents(b / "run.h5")
    assert sorted(da) == sorted(db)
    for key in da:
        np.testing.assert_array_equal(da[key], db[key], err_msg=key)
    assert (a / "extractions.csv").read_text() == (b / "extractions.csv").read_text()
    sa, sb = (json.loads((f / "summary.json").read_text()) for f in (a, b))
    assert sorted(sa) == sorted(sb)
    for key in sa:
        if key not in TIMES + skip:
            assert sa[key] == sb[key], key


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    """Seed 1 computes its stages into a store; seed 2 starts from them; seed 2 again computes them."""
    root = tmp_path_factory.mktemp("shared")
    store = InitialStates(root / "states")
    first = run_experiment(RunConfig.build(**FAST, seed=1), root / "seed1", initial_state=store)
    second = run_experiment(RunConfig.build(**FAST, seed=2), root / "seed2", initial_state=store)
    alone = run_experiment(RunConfig.build(**FAST, seed=2), root / "alone")
    return root, store, first, second, alone


def test_a_run_from_a_stored_initial_state_is_bit_identical(shared):
    root, store, first, second, alone = shared
    key = initial_state_key(RunConfig.build(**FAST, seed=2))
    assert [p.name for p in store.folder.iterdir()] == [key]  # one entry, no temporary left
    assert first.summary["initial_state"] is None and alone.summary["initial_state"] is None
    assert second.summary["initial_state"] == key and second.summary["resumes"] == 0
    assert second.summary["regime"] == "triggered" and second.summary["n_extractions"] >= 3
    assert first.rows[1]["extracted_id"] != second.rows[1]["extracted_id"]  # its own seed's order
    assert_same_folders(root / "alone", root / "seed2")
    log = (root / "seed2" / "run.log").read_text()
    assert f"initial state {key} shared from {store.folder}" in log and "by seed 1" in log
    assert "settled: z = " in log and "config hash " + RunConfig.build(**FAST, seed=2).config_hash() in log
    assert "checkpoint after extraction 0" in log  # its own, so that a kill loses nothing
    assert "resumed" not in log
    with h5py.File(root / "seed2" / "run.h5") as h5:
        assert json.loads(h5.attrs["config"])["seed"] == 2
    # the entry holds computed frames in checkpoint format 4, which builds before the captures read too
    entry = store.folder / key
    assert read_checkpoint_meta(entry)["format"] == 4
    frames = read_checkpoint(entry)[3]
    assert sum(map(len, frames)) > 0
    assert all("contact_kind" in f and "captured" not in f for group in frames for f in group)


def test_a_run_from_a_stored_state_resumes_after_a_crash(shared, tmp_path):
    root, store, _, _, _ = shared

    class Stop(Exception):
        pass

    def crash(info):
        if info["n"] == 3 and info["stage"] == "extract":
            raise Stop()

    out = tmp_path / "cut"
    with pytest.raises(Stop):
        Experiment(RunConfig.build(**FAST, seed=2), initial_state=store).run(out, progress=crash)
    resumed = Experiment.resume(out)
    result = resumed.run(out)
    assert result.summary["initial_state"] == initial_state_key(resumed.cfg) and result.summary["resumes"] == 1
    assert_same_folders(root / "alone", out, skip=("resumes",))


def test_the_stored_state_is_keyed_by_the_stage_fields_only(shared):
    _, store, _, _, _ = shared
    cfg = RunConfig.build(**FAST, seed=2)
    # what acts only after n = 0 shares the state ...
    for change in (dict(seed=7), dict(interval=2.0), dict(max_extractions=3), dict(threads=2),
                   dict(checkpoint_every=0), dict(snapshot_every=3), dict(extraction_speed=0.4)):
        assert initial_state_key(cfg.model_copy(update=change)) == initial_state_key(cfg), change
    # ... what enters the stages or what they store does not
    for change in (dict(theta=25.0), dict(settle_time=0.4), dict(dt=3e-5), dict(contact_threshold=0.001),
                   dict(energy_balance=True), dict(frame_interval=0.2), dict(avalanche_threshold=0.5)):
        assert initial_state_key(cfg.model_copy(update=change)) != initial_state_key(cfg), change
    assert store.get(cfg.model_copy(update=dict(theta=25.0))) is None


@pytest.mark.unit
def test_every_field_enters_the_stages_or_acts_after_them():
    assert sorted(STAGE_FIELDS + AFTER_STAGE_FIELDS) == sorted(RunConfig.model_fields)
    assert not set(STAGE_FIELDS) & set(AFTER_STAGE_FIELDS)


def test_a_damaged_stored_state_is_refused_in_one_line(shared, tmp_path):
    _, store, _, _, _ = shared
    import shutil

    copy = InitialStates(tmp_path / "states")
    shutil.copytree(store.folder, copy.folder)
    cfg = RunConfig.build(**FAST, seed=3)
    (copy.path(cfg) / "checkpoint.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ConfigError, match=r"^initial_state: .*damaged stored initial state") as exc:
        Experiment(cfg, initial_state=copy)
    assert "\n" not in str(exc.value)


def test_cli_initial_state(shared, tmp_path, capsys):
    root, store, _, _, _ = shared
    toml = tmp_path / "fast.toml"
    toml.write_text("\n".join(f"{k} = {json.dumps(v)}" for k, v in FAST.items()) + "\n")
    out = tmp_path / "cli"
    assert main(["run", str(toml), "--seed", "2", "--out", str(out), "--initial-state", str(store.folder),
                 "--quiet"]) == 0
    assert "initial state" in capsys.readouterr().out
    assert_same_folders(root / "alone", out)
    assert main(["run", "--resume", str(out), "--initial-state", str(store.folder)]) == 2
    assert "initial_state" in capsys.readouterr().err


def test_an_instant_avalanche_is_computed_once_per_point(tmp_path):
    """At 30 deg the pile slides out during the stages (regime instant): a seed started from the
    stored state ends at once, with the result of one that computed them, frames included."""
    cfg = dict(FAST, theta=30.0)
    store = InitialStates(tmp_path / "states")
    first = run_experiment(RunConfig.build(**cfg, seed=1), tmp_path / "seed1", initial_state=store)
    assert first.summary["regime"] == "instant" and first.summary["n_extractions"] == 0
    second = run_experiment(RunConfig.build(**cfg, seed=2), tmp_path / "seed2", initial_state=store)
    run_experiment(RunConfig.build(**cfg, seed=2), tmp_path / "alone")
    assert second.summary["initial_state"] is not None and second.summary["steps"] == first.summary["steps"]
    with h5py.File(tmp_path / "seed2" / "run.h5") as h5:
        assert len(h5["frames"]) > 0  # the collapse, during the stages
    assert not (tmp_path / "seed2" / "checkpoint.npz").exists()
    assert_same_folders(tmp_path / "alone", tmp_path / "seed2")
