"""`tiltdem run` used as a person uses it: with the progress bar on, twice into the same folder,
with TOML files of either layout, stopped early, resumed, replayed (issue 10).

Runs are tiny (90 spheres, stages of a few tenths of a second) so each costs about a second.
"""

from __future__ import annotations

import json
import re

import h5py
import numpy as np
import pytest

from tiltdem.cli import main
from tiltdem.config import RunConfig
from tiltdem.errors import ConfigError
from tiltdem.protocol.experiment import Experiment
from tiltdem.protocol.stages import Protocol
from tiltdem.protocol.summary import outcome_line

QUICK = "settle_time = 0.2\nshake_time = 0.2\nrest_time = 0.1\ninterval = 0.2\n"
# adaptive: the cap must leave room for rest_min_time + rest_window
QUICK_ADAPTIVE = ("settle_time = 0.2\nshake_time = 0.2\nrest_time = 0.1\ninterval = 0.6\nadaptive_interval = true\n"
                  "rest_min_time = 0.1\nrest_window = 0.1\n")


def _toml(tmp_path, text: str, name: str = "quick.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def _percentages(err: str) -> list[int]:
    return [int(p) for p in re.findall(r"(\d+)%\|", err)]


def _interrupted_run(tmp_path, text: str, when) -> None:
    """A run of the TOML ``text`` into tmp_path / "r", stopped by Ctrl-C at the first progress call
    for which ``when(info)`` is true (as a person pressing Ctrl-C there)."""
    def stop(info):
        if when(info):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        Experiment(RunConfig.from_toml(_toml(tmp_path, text))).run(tmp_path / "r", progress=stop)


# ---------------------------------------------------------------- 1, 7: the progress bar
@pytest.mark.parametrize("text", [QUICK + "max_extractions = 3\n", QUICK_ADAPTIVE + "max_extractions = 4\n",
                                  QUICK_ADAPTIVE + "theta = 30\n"], ids=["fixed", "adaptive", "adaptive-avalanche"])
def test_progress_bar_on(text, tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", _toml(tmp_path, text), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert "Traceback" not in err and "switched off" not in err
    pct = _percentages(err)
    assert pct and pct[-1] == 100, err[-500:]
    assert pct == sorted(pct), f"the percentage went backwards: {pct}"
    assert "kernels" in err


@pytest.mark.unit
def test_rate_and_eta_count_from_the_kernels_being_ready():
    import io

    from tiltdem import progress

    clock = iter([30.0, 31.0, 32.0])  # the kernels were ready after 30 s of compiling
    cfg = RunConfig(max_extractions=10)  # fixed 3 s intervals: 4 s of stages + 30 s
    sink = io.StringIO()
    bar = progress.RunProgress(cfg, cached=False, file=sink, clock=lambda: next(clock))
    bar({"t": 0.0, "n": 0, "stage": "ready", "step": 0})
    bar({"t": 1.0, "n": 0, "stage": "settle", "step": 25_000})  # 1 s later: 25 000 steps/s, not 25 000 / 31
    assert "25,000 steps/s" in bar.bar.bar_format
    bar({"t": 2.0, "n": 0, "stage": "shake", "step": 50_000})
    assert "ETA 00:32" in bar.bar.bar_format  # 32 s of simulated time left at 1 s per simulated second
    assert bar.fraction == pytest.approx(2.0 / 34.0, abs=1e-3)
    bar.close(finished=False)
    assert "100%" not in sink.getvalue()


def test_progress_bar_on_resume_restarts_its_rate(tmp_path, capsys, monkeypatch):
    out = tmp_path / "r"
    _interrupted_run(tmp_path, QUICK + "max_extractions = 4\ncheckpoint_every = 1\n", lambda info: info["n"] == 3)
    capsys.readouterr()
    assert main(["run", "--resume", str(out)]) == 0
    io = capsys.readouterr()
    assert "resuming after extraction" in io.out
    pct = _percentages(io.err)
    assert pct[-1] == 100 and pct == sorted(pct)
    assert "Traceback" not in io.err
    assert "resumed after extraction" in (out / "run.log").read_text()


def test_a_broken_display_cannot_fail_the_run(tmp_path, capsys, monkeypatch):
    from tiltdem.progress import RunProgress

    def broken(self, info):
        raise TypeError("unsupported format string passed to NoneType.__format__")

    monkeypatch.setattr(RunProgress, "_update", broken)
    out = tmp_path / "r"
    assert main(["run", _toml(tmp_path, QUICK + "max_extractions = 2\n"), "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert err.count("progress display switched off") == 1
    assert json.loads((out / "summary.json").read_text())["status"] == "completed"


def test_ctrl_c_leaves_the_bar_short_of_100(tmp_path, capsys, monkeypatch):
    from tiltdem.protocol import experiment, observers

    class CtrlCAt2(observers.Observer):  # Ctrl-C once extraction 2's row is recorded
        def row(self, exp, row, fields):
            if row["n"] == 2:
                raise KeyboardInterrupt

    monkeypatch.setattr(experiment, "standard_observers", lambda cfg: observers.standard_observers(cfg) + [CtrlCAt2()])
    out = tmp_path / "r"
    assert main(["run", _toml(tmp_path, QUICK + "max_extractions = 5\n"), "--out", str(out)]) == 130
    err = capsys.readouterr().err
    assert max(_percentages(err)) < 100
    assert f"tiltdem run --resume {out}" in err


def test_wall_time_leaves_the_compilation_out(tmp_path, monkeypatch):
    import time

    from tiltdem.protocol import experiment

    real = experiment.warm_up_kernels

    def slow_compile(cfg):  # a first run: 2 s of compiling before the first step
        time.sleep(2.0)
        return real(cfg) + 2.0

    monkeypatch.setattr(experiment, "warm_up_kernels", slow_compile)
    cfg = RunConfig.from_toml(_toml(tmp_path, QUICK + "max_extractions = 1\n"))
    t0 = time.perf_counter()
    s = Experiment(cfg).run(tmp_path / "r").summary
    elapsed = time.perf_counter() - t0
    assert s["compile_time"] >= 2.0
    assert 0 < s["wall_time"] <= elapsed - 2.0


def test_ctrl_c_while_compiling_counts_as_compiling(tmp_path, monkeypatch):
    import time

    from tiltdem.protocol import experiment

    def interrupted_compile(cfg):
        time.sleep(0.5)
        raise KeyboardInterrupt

    monkeypatch.setattr(experiment, "warm_up_kernels", interrupted_compile)
    cfg = RunConfig.from_toml(_toml(tmp_path, QUICK + "max_extractions = 1\n"))
    with pytest.raises(KeyboardInterrupt):
        Experiment(cfg).run(tmp_path / "r")
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert s["status"] == "interrupted" and s["stopped_by"] == "interrupted"
    assert 0.5 <= s["compile_time"] < 10 and s["wall_time"] < 1.0


# ---------------------------------------------------------------- 2: folders
def test_a_run_folder_is_never_overwritten_silently(tmp_path, capsys):
    toml = _toml(tmp_path, QUICK + "max_extractions = 1\n")
    out = tmp_path / "r"
    assert main(["run", toml, "--out", str(out), "--quiet"]) == 0
    (out / "figures").mkdir()
    (out / "figures" / "fig1.png").write_text("stale")
    capsys.readouterr()
    assert main(["run", toml, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert str(out) in err and "--force" in err and "holds a run already (completed)" in err
    assert (out / "figures" / "fig1.png").exists()
    assert main(["run", toml, "--out", str(out), "--quiet", "--force"]) == 0
    assert not (out / "figures").exists(), "--force clears the whole folder"


def test_an_interrupted_run_folder_offers_resume(tmp_path, capsys):
    out = tmp_path / "r"
    _interrupted_run(tmp_path, QUICK + "max_extractions = 3\n", lambda info: info["n"] == 1)
    assert main(["run", _toml(tmp_path, QUICK + "max_extractions = 3\n"), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"tiltdem run --resume {out}" in err and "(interrupted)" in err


@pytest.mark.unit
def test_force_never_clears_a_folder_that_is_not_a_run(tmp_path, capsys):
    other = tmp_path / "data"
    other.mkdir()
    (other / "thesis.tex").write_text("precious")
    assert main(["run", "--out", str(other), "--quiet", "--force"]) == 2
    assert "is not a run folder" in capsys.readouterr().err
    assert (other / "thesis.tex").exists()


@pytest.mark.unit
def test_default_names_tell_every_config_apart():
    base = RunConfig()
    assert base.run_name() == "s1-theta20-mu0.7-seed1"
    names = {RunConfig(**kw).run_name() for kw in
             ({}, {"kn": 2e4}, {"fence_height": 0.2}, {"dt": 2e-5}, {"interval": 2.0}, {"adaptive_interval": True},
              {"adaptive_interval": True, "rest_min_time": 0.5}, {"max_extractions": 5}, {"seed": 2})}
    assert len(names) == 9
    assert RunConfig(theta=20.0000001).run_name() != base.run_name() != RunConfig(mu=0.70000004).run_name()
    assert RunConfig(extraction_order=(3, 4)).run_name().startswith("s1-theta20-mu0.7-order-")
    assert RunConfig(threads=2).run_name() == base.run_name(), "threads give the same bits: the same run"
    assert RunConfig(checkpoint_every=1).run_name() == base.run_name()
    assert RunConfig(adaptive_interval=True).run_name() == "s1-theta20-mu0.7-seed1-adaptive"


# ---------------------------------------------------------------- 3, 11: TOML files and messages
@pytest.mark.unit
def test_toml_top_level_and_run_table_are_merged(tmp_path):
    cfg = RunConfig.from_toml(_toml(tmp_path, "theta = 22\n[run]\nmu = 0.5\n"))
    assert cfg.theta == 22 and cfg.mu == 0.5


@pytest.mark.unit
def test_toml_key_in_both_places_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="theta: given both at top level and under"):
        RunConfig.from_toml(_toml(tmp_path, "theta = 22\n[run]\ntheta = 25\n"))


@pytest.mark.unit
def test_a_sweep_file_given_to_run_says_so(tmp_path, capsys):
    sweep = _toml(tmp_path, '[sweep]\nname = "x"\nseeds = [1]\n[grid]\ntheta = [10, 20]\n', "s.toml")
    assert main(["run", sweep, "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "is a sweep file" in err and f"tiltdem sweep {sweep}" in err


@pytest.mark.unit
def test_unknown_table_is_refused(tmp_path):
    with pytest.raises(ConfigError, match=r"unknown table\(s\) \[params\]"):
        RunConfig.from_toml(_toml(tmp_path, "[params]\ntheta = 22\n"))


@pytest.mark.parametrize("make,message", [
    (lambda p: p / "missing", "resume: no folder"),
    (lambda p: (p / "empty").mkdir() or p / "empty", "is not a run folder"),
])
@pytest.mark.unit
def test_resume_says_what_is_wrong(make, message, tmp_path, capsys):
    assert main(["run", "--resume", str(make(tmp_path))]) == 2
    assert message in capsys.readouterr().err


def test_resume_without_checkpoint_says_so(tmp_path, capsys):
    out = tmp_path / "r"
    _interrupted_run(tmp_path, QUICK + "max_extractions = 3\n", lambda info: info["stage"] == "shake")
    assert main(["run", "--resume", str(out)]) == 2
    assert "has no checkpoint: the run stopped before its first one" in capsys.readouterr().err


@pytest.mark.unit
def test_help_shows_defaults_units_and_whole_ranges(capsys):
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "tilt of the plane from the horizontal [deg]; default 20; in (0, 90) deg" in text
    assert "default 4e-05" in text and "9223372036854775807" in text and "e+18" not in text


# ---------------------------------------------------------------- 4, 5: undecided runs, large slides
def test_a_run_stopped_early_is_undecided(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", _toml(tmp_path, QUICK + "max_extractions = 2\n"), "--out", str(out), "--quiet"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["regime"] is None and s["stopped_by"] == "max_extractions" and s["n_c"] is None
    assert "regime = undecided (stopped by max_extractions after 2 extractions" in capsys.readouterr().out


def test_a_pile_emptied_by_the_last_allowed_extraction_is_none_not_undecided(tmp_path, monkeypatch):
    # a box with nothing inside after extraction 2: as if the last spheres had left
    original = Protocol.inside_ids

    def emptied(self):
        return original(self)[:0] if len(self.rows) > 2 else original(self)

    monkeypatch.setattr(Protocol, "inside_ids", emptied)
    cfg = RunConfig.from_toml(_toml(tmp_path, QUICK + "max_extractions = 2\n"))
    s = Experiment(cfg).run().summary
    assert s["stopped_by"] == "empty" and s["regime"] == "none"


def test_an_avalanche_is_decided_and_its_migration_reported(tmp_path):
    cfg = RunConfig.from_toml(_toml(tmp_path, QUICK + "theta = 30\n"))
    s = Experiment(cfg).run().summary
    assert s["regime"] in ("triggered", "instant") and s["stopped_by"] == "avalanche"
    assert s["n_at_r_m"] == s["n_c"] and s["N_out_at_r_m"] > 0


@pytest.mark.unit
def test_the_report_shows_a_large_slide_without_avalanche():
    s = {"regime": "none", "stopped_by": "empty", "n_c": None, "n_s": None, "z0": 4.7, "z_c": None, "r_m": 0.696,
         "n_at_r_m": 12, "N_out_at_r_m": 55, "n_extractions": 24, "sim_time": 80.0, "wall_time": 9.0}
    line = outcome_line(s)
    assert "regime = none" in line and "r_m = 0.696 (largest migration: 55 spheres left after extraction 12)" in line


# ---------------------------------------------------------------- 8: threads on a small pile
def test_threads_on_a_small_pile_warn(tmp_path, capsys):
    out = tmp_path / "r"
    toml = _toml(tmp_path, "settle_time = 0.05\nshake_time = 0.05\nrest_time = 0.05\nmax_extractions = 0\n")
    assert main(["run", toml, "--threads", "2", "--out", str(out), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "threads = 2 with N0 = 90: the threaded step pays from 372 spheres" in err
    assert "warning: threads = 2 with N0 = 90" in (out / "run.log").read_text()


# ---------------------------------------------------------------- the run log
def test_run_log_tells_the_run(tmp_path):
    cfg = RunConfig.from_toml(_toml(tmp_path, QUICK + "max_extractions = 3\n"))
    Experiment(cfg).run(tmp_path / "r")
    log = (tmp_path / "r" / "run.log").read_text()
    for text in ("tiltdem ", "kernels ready in", "settled: z =", "shaken:", "initial state: N_in = 90",
                 "extraction 3: sphere", "completed: regime = undecided"):
        assert text in log, text
    assert log.count("extraction ") >= 3


# ---------------------------------------------------------------- replaying an extraction sequence
def _table(folder):
    with h5py.File(folder / "run.h5") as h5:
        return {k: h5["extractions"][k][()] for k in h5["extractions"]}


def test_replaying_a_runs_own_sequence_reproduces_it_bit_for_bit(tmp_path, capsys):
    toml = _toml(tmp_path, QUICK + "max_extractions = 6\ntheta = 24\n")
    first, replay = tmp_path / "first", tmp_path / "replay"
    assert main(["run", toml, "--out", str(first), "--quiet", "--seed", "3"]) == 0
    ids = _table(first)["extracted_id"][1:]
    order = tmp_path / "order.txt"
    order.write_text("# the sequence of run 'first'\n" + "\n".join(str(i) for i in ids) + "\n")
    assert main(["run", toml, "--out", str(replay), "--quiet", "--extraction-order", str(order)]) == 0
    a, b = _table(first), _table(replay)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    with h5py.File(first / "run.h5") as f, h5py.File(replay / "run.h5") as g:
        last = sorted(f["snapshots"])[-1]
        np.testing.assert_array_equal(f["snapshots"][last]["position"][()], g["snapshots"][last]["position"][()])
    s = json.loads((replay / "summary.json").read_text())
    assert s["config"]["extraction_order"] == [int(i) for i in ids]


def test_an_order_is_followed_and_a_repeat_refused(tmp_path, capsys):
    toml = _toml(tmp_path, QUICK + "max_extractions = 3\n")
    order = tmp_path / "order.txt"
    order.write_text("5\n7\n11\n")
    out = tmp_path / "ok"
    assert main(["run", toml, "--out", str(out), "--quiet", "--extraction-order", str(order)]) == 0
    assert list(_table(out)["extracted_id"][1:]) == [5, 7, 11]
    order.write_text("5\n5\n")  # refused before anything runs
    assert main(["run", toml, "--out", str(tmp_path / "x"), "--quiet", "--extraction-order", str(order)]) == 2
    assert "extraction_order repeats id 5 (entry 2)" in capsys.readouterr().err


def test_an_order_id_that_left_is_an_error_naming_the_extraction_or_skipped(tmp_path, capsys):
    # at 30 deg spheres migrate from the first intervals on: take the run's own first two extractions,
    # then a sphere that had migrated by the end of the second one
    text = QUICK + "theta = 30\nstop_after_avalanche = false\nmax_extractions = 3\n"
    toml = _toml(tmp_path, text)
    first = tmp_path / "first"
    assert main(["run", toml, "--out", str(first), "--quiet"]) == 0
    ids = [int(i) for i in _table(first)["extracted_id"][1:3]]
    with h5py.File(first / "run.h5") as h5:
        left = set(range(90)) - set(h5["snapshots/n_00002/id"][()].tolist()) - set(ids)
    assert left, "no sphere migrated by extraction 2 at 30 deg: the test needs a slide"
    gone = min(left)
    order = tmp_path / "order.txt"
    order.write_text(f"{ids[0]}\n{ids[1]}\n{gone}\n")
    out = tmp_path / "r"
    assert main(["run", toml, "--out", str(out), "--quiet", "--extraction-order", str(order)]) == 2
    err = capsys.readouterr().err
    assert f"extraction_order: extraction 3: sphere {gone} (entry 3 of extraction_order) is not inside the fence: " \
           "it migrated out of the box" in err
    assert json.loads((out / "summary.json").read_text())["status"] == "failed"
    skip = _toml(tmp_path, text + "extraction_order_missing = 'skip'\n", "skip.toml")
    out = tmp_path / "s"
    assert main(["run", skip, "--out", str(out), "--quiet", "--extraction-order", str(order)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["stopped_by"] == "order_exhausted" and s["n_extractions"] == 2
    assert f"skipped sphere {gone}" in (out / "run.log").read_text()


@pytest.mark.parametrize("text,message", [
    ("1\nabc\n", "line 2: 'abc' is not a sphere id"), ("90\n", "ids must be in [0, 89]"),
    ("# none\n", "holds no sphere id"), ("n,t,extracted_id\n0,0,-1\n", "records no extraction"),
    ("n,t,extracted_id\n0,0,-1\n1,3,\n", "line 3: extracted_id '' is not a sphere id"),
    ("n,t,extracted_id\n0,0,-1\n1,3\n", "line 3: extracted_id '' is not a sphere id")])
@pytest.mark.unit
def test_bad_order_files_are_refused(text, message, tmp_path, capsys):
    order = tmp_path / "order.txt"
    order.write_text(text)
    assert main(["run", "--extraction-order", str(order), "--out", str(tmp_path / "r"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("tiltdem: error: extraction_order:") and message in err


@pytest.mark.unit
def test_phases_count_undecided_runs_apart():
    import pandas as pd

    from tiltdem.sweeps.phases import phase_table

    df = pd.DataFrame({"theta": [16, 16, 16, 18, 18, 20, 20, 20], "W_d": 8, "mu": 0.7, "status": "done",
                       "regime": ["none", None, None, None, None, "none", "none", None], "r_m": 0.1, "n_c": None,
                       "z_c": None})
    t = phase_table(df).set_index("theta")
    assert t.loc[16, "regime"] == "undecided" and t.loc[16, "frac_undecided"] == pytest.approx(2 / 3)
    assert t.loc[18, "regime"] == "undecided" and t.loc[18, "frac_none"] == 0.0
    assert t.loc[20, "regime"] == "none" and t.loc[20, "frac_none"] == pytest.approx(2 / 3)


@pytest.mark.unit
def test_every_command_and_argument_is_described():
    """`tiltdem COMMAND --help` explains itself: a description per command, a help line per argument."""
    import argparse

    from tiltdem.cli import _parser

    parser = _parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    missing = []
    for name, p in sub.choices.items():
        if not p.description:
            missing.append(f"{name}: no description")
        for action in p._actions:
            if not isinstance(action, argparse._HelpAction) and not action.help:
                missing.append(f"{name} {'/'.join(action.option_strings) or action.dest}: no help")
    assert not missing, "\n".join(missing)


@pytest.mark.unit
def test_an_empty_order_is_refused():
    with pytest.raises(ConfigError, match="extraction_order: extraction_order is empty"):
        RunConfig.build(extraction_order=())


def test_resume_is_offered_only_where_it_works(tmp_path, capsys):
    out = tmp_path / "r"
    _interrupted_run(tmp_path, QUICK + "max_extractions = 3\n", lambda info: info["stage"] == "shake")
    assert main(["run", _toml(tmp_path, QUICK + "max_extractions = 3\n"), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "(interrupted)" in err and "--resume" not in err and "--force" in err


@pytest.mark.parametrize("line,name", [("vmax = inf", "vmax"), ("trace_interval = inf", "trace_interval"),
                                       ("theta = nan", "theta")])
@pytest.mark.unit
def test_toml_infinities_are_refused(line, name, tmp_path, capsys):
    """TOML writes inf and nan; `vmax = inf` would switch the blow-up check off without a word."""
    assert main(["run", _toml(tmp_path, line + "\n"), "--out", str(tmp_path / "r"), "--quiet"]) == 2
    assert capsys.readouterr().err.strip() == f"tiltdem: error: {name}: got {line.split()[-1]}: Input should be a finite number"


def test_resume_of_a_checkpoint_from_another_build_says_so(tmp_path, capsys):
    """A checkpoint whose config has a parameter this tiltdem does not know (renamed or removed):
    a one-line error, no pydantic traceback."""
    from tiltdem.storage.checkpoint import read_checkpoint, write_checkpoint

    out = tmp_path / "r"
    _interrupted_run(tmp_path, QUICK + "max_extractions = 3\n", lambda info: info["n"] == 1)
    scene, meta, recent, frames = read_checkpoint(out)
    meta["config"]["tilt"] = 20.0  # a parameter of another build
    write_checkpoint(out, scene, meta, recent, frames)
    assert main(["run", "--resume", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "does not fit this tiltdem (parameters: tilt)" in err
