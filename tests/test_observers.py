"""The experiment's outputs are observers: a new one is registered, not written into the protocol;
they do not change the physics; they survive a resume; Experiment.resume refuses what it cannot do."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest

from tiltdem.config import RunConfig
from tiltdem.errors import ConfigError
from tiltdem.measure.contacts import scene_fields
from tiltdem.protocol.experiment import Experiment
from tiltdem.protocol.observers import CollapseFrames, Observer, Periodic, Snapshots, sphere_state

# 90 spheres at 16 deg, 0.5 s intervals: five extractions, no sphere leaves (a few seconds)
QUICK = dict(scale=1, theta=16.0, settle_time=0.3, shake_time=0.2, rest_time=0.1, interval=0.5, max_extractions=5,
             checkpoint_every=1)


class Stop(Exception):
    pass


class Recorder(Observer):
    """Everything it is told, in order."""

    def __init__(self):
        self.events: list[tuple] = []
        self.rows: list[dict] = []
        self.z_from_fields: list[float] = []
        self.summary: dict | None = None

    def open(self, exp):
        self.events.append(("open", exp.files is not None))

    def ready(self, exp):
        self.events.append(("ready",))

    def chunk(self, exp, n, stage):
        self.events.append(("chunk", n, stage, exp.scene.step))

    def stage_end(self, exp, n, stage):
        self.events.append(("stage_end", n, stage))

    def row(self, exp, row, fields):
        self.events.append(("row", row["n"]))
        self.rows.append(dict(row))
        z, _ = fields
        self.z_from_fields.append(float(z[exp.protocol.inside_ids()].mean()))

    def end(self, exp, summary):
        self.events.append(("end", summary["status"]))
        self.summary = summary


def test_a_registered_observer_is_told_every_row_and_the_end(tmp_path):
    exp = Experiment(RunConfig.build(**QUICK))
    seen = exp.observe(Recorder())
    result = exp.run(tmp_path / "r")
    assert seen.rows == result.rows and [r["n"] for r in seen.rows] == list(range(len(result.rows)))
    assert seen.summary == result.summary == json.loads((tmp_path / "r" / "summary.json").read_text())
    assert seen.events[0] == ("open", True) and seen.events[1] == ("ready",) and seen.events[-1] == ("end", "completed")
    # the fields given with a row are those it was measured from
    assert len(result.rows) == QUICK["max_extractions"] + 1
    assert seen.z_from_fields == pytest.approx([r["z_mean"] for r in result.rows], rel=1e-12)
    # chunks every frame_interval of each stage, in the protocol's order, each stage closed by stage_end
    chunk = exp.protocol.cadence.chunk
    stages = [e[2] for e in seen.events if e[0] == "stage_end"]
    assert stages == ["settle", "shake", "rest"] + ["extract"] * (len(result.rows) - 1)
    steps = [e[3] for e in seen.events if e[0] == "chunk"]
    assert steps == list(range(chunk, result.summary["steps"] + 1, chunk))
    # every row comes after its interval's end and before the next stage
    k_rest = seen.events.index(("stage_end", 0, "rest"))
    assert seen.events[k_rest + 1] == ("row", 0)


def test_outputs_do_not_change_the_physics():
    """Without snapshots and frames (whose contact lists refresh the neighbour lists at other
    moments) the rows are the same, bit for bit."""
    cfg = RunConfig.build(**QUICK)
    full = Experiment(cfg).run()
    bare = Experiment(cfg)
    for kind in (Snapshots, CollapseFrames):
        bare.observers.remove(bare.observers.find(kind))
    result = bare.run()
    assert result.rows == full.rows and result.snapshots == []
    assert len(full.snapshots) == len(full.rows)


def test_an_observer_can_be_left_out_of_the_run_folder(tmp_path):
    exp = Experiment(RunConfig.build(**QUICK))
    exp.observers.remove(exp.observers.find(Snapshots))
    exp.run(tmp_path / "r")
    with h5py.File(tmp_path / "r" / "run.h5") as h5:
        assert len(h5["snapshots"]) == 0 and len(h5["extractions/n"]) == QUICK["max_extractions"] + 1


class Counter(Observer):
    """Counts the rows of a run across resumes (its count goes into the checkpoint) and reports it."""

    def __init__(self):
        self.count = 0

    def row(self, exp, row, fields):
        self.count += 1

    def checkpoint(self):
        return {"counter_rows": self.count}

    def restore(self, meta):
        self.count = meta.get("counter_rows", 0)

    def summary_fields(self):
        return {"rows_counted": self.count}


def test_an_observer_keeps_its_state_over_a_resume(tmp_path):
    out = tmp_path / "r"
    exp = Experiment(RunConfig.build(**QUICK))
    exp.observe(Counter())

    class CrashIn3(Observer):
        def chunk(self, exp, n, stage):
            if n == 3 and stage == "extract":
                raise Stop()

    exp.observe(CrashIn3())
    with pytest.raises(Stop):
        exp.run(out)
    assert json.loads((out / "summary.json").read_text())["rows_counted"] == 3  # rows 0, 1, 2
    resumed = Experiment.resume(out)
    counter = resumed.observe(Counter())
    assert counter.count == 3  # from the checkpoint after extraction 2
    result = resumed.run(out)
    assert counter.count == len(result.rows) == QUICK["max_extractions"] + 1
    assert json.loads((out / "summary.json").read_text())["rows_counted"] == counter.count


def test_resume_refuses_a_finished_run_in_one_line(tmp_path):
    out = tmp_path / "r"
    Experiment(RunConfig.build(**{**QUICK, "max_extractions": 1})).run(out)
    with pytest.raises(ConfigError) as refused:
        Experiment.resume(out)
    assert refused.value.parameter == "resume"
    assert str(refused.value) == f"resume: {out} is a completed run: nothing to resume"
    for folder, message in ((tmp_path / "none", "no folder"), (tmp_path, "is not a run folder")):
        with pytest.raises(ConfigError, match=message) as refused:
            Experiment.resume(folder)
        assert refused.value.parameter == "resume" and "\n" not in str(refused.value)


@pytest.mark.unit
def test_periodic_trigger():
    assert [n for n in range(10) if Periodic(3)(n)] == [0, 3, 6, 9]
    assert not any(Periodic(0)(n) for n in range(10))


class Captures(Observer):
    """At every chunk: the collapse frame of that instant, computed from the scene, and the scene's capture."""

    def __init__(self, threshold):
        self.seen: list[tuple[dict, dict]] = []
        self.threshold = threshold

    def chunk(self, exp, n, stage):
        z, e, _ = scene_fields(exp.scene, self.threshold)
        self.seen.append((sphere_state(exp.scene, n, z, e), {"n": n, "captured": 1, **exp.scene.capture()}))


def test_a_frame_from_a_capture_is_the_frame_of_that_instant():
    """CollapseFrames holds captures and computes the frames it writes from them, later: the same
    arrays, to the bit, as the frames computed from the scene at the instants captured (settle, shake
    with the container moving, the extractions; a contact threshold above 0 too)."""
    cfg = RunConfig.build(**QUICK, contact_threshold=1e-4)
    exp = Experiment(cfg)
    seen = exp.observe(Captures(cfg.contact_threshold * cfg.diameter))
    exp.run()
    frames = CollapseFrames(1, 0.8, cfg.contact_threshold * cfg.diameter)
    assert len(seen.seen) > 10
    for then, held in seen.seen:  # computed after the run: the capture kept its own copies
        later = frames.frame(exp, held)
        assert then.keys() == later.keys()
        for key, value in then.items():
            if isinstance(value, np.ndarray):
                assert value.dtype == later[key].dtype, key
                np.testing.assert_array_equal(value, later[key], err_msg=key)
            else:
                assert type(value) is type(later[key]) and value == later[key], key


def test_frames_held_by_an_earlier_checkpoint_are_written_as_they_are():
    """A checkpoint of an earlier build holds computed frames, not captures: a resumed run writes them unchanged."""

    class Files:
        def __init__(self):
            self.frames = []

        def add_frame(self, frame):
            self.frames.append(frame)

    class Exp:
        files = Files()

    frames = CollapseFrames(3, 0.8, 0.0)
    old = {"n": 4, "t": 1.5, "step": 100, "id": [0, 1]}
    frames.restore({"frames": [[old]], "frames_n": 4})
    frames.row(Exp, {"r": 0.9}, ())
    assert Exp.files.frames == [old] and not frames.groups


def test_a_run_whose_last_trace_write_fails_still_writes_its_summary(tmp_path, monkeypatch):
    """The trace is written at each interval's end and at the run's end (Observer.finish): if that
    write fails, the run is failed, says why in summary.json, and raises; the write is not tried twice."""
    from tiltdem.storage.output import RunWriter

    calls = []

    def broken(self, trace):
        calls.append(len(trace))
        raise OSError("disk full")

    exp = Experiment(RunConfig.build(**QUICK))
    seen = exp.observe(Recorder())
    monkeypatch.setattr(RunWriter, "add_trace", broken)
    with pytest.raises(OSError, match="disk full"):
        exp.run(tmp_path / "r")
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert summary["status"] == "failed" and "OSError: disk full" in summary["error"]
    assert len(calls) == 1 and seen.events[-1] == ("end", "failed")
