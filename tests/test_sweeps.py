"""Sweeps on Dask: a tiny sweep on a local two-worker cluster, resuming, failures, the catalog, figures.

The runs are 90-sphere runs with short stages (about a second each). Tests that need a cluster share
one module-scoped two-worker cluster, created after the test that starts its own (so that no more
than two worker processes exist at a time).
"""

from __future__ import annotations

import json
import logging
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest

from tiltdem.cli import main
from tiltdem.config import RunConfig
from tiltdem.errors import ConfigError
from tiltdem.sweeps import Catalog, load_sweep, parse_sweep, phase_table, run_sweep
from tiltdem.sweeps.catalog import time_table
from tiltdem.sweeps.estimate import human, run_seconds, stage_seconds, sweep_seconds
from tiltdem.sweeps.keys import key_of_config, run_key
from tiltdem.sweeps.sweep import WORKER_ENV

# the fixed interval (shorter than the adaptive criterion allows): sweeps default to the adaptive one
TINY = {"scale": 1, "settle_time": 0.2, "shake_time": 0.2, "rest_time": 0.1, "interval": 0.3, "max_extractions": 5,
        "adaptive_interval": False}
THETAS = [20.0, 30.0]
SEEDS = [1, 2, 3]
# a run that raises: at 80 deg the front row rolls over the fence faster than vmax (NumericalInstability)
FAILING = {"theta": 80.0, "vmax": 0.6}
COMPARED = ["hash", "status", "attempts", "folder", "theta", "scale", "seed", "N0", "z0", "z_settle", "N_out0", "n_c",
            "n_s", "z_c", "r_m", "regime", "n_extractions", "steps", "sim_time"]


def tiny_toml(path: Path, name: str = "tiny", points: list[dict] | None = None, seeds=SEEDS) -> Path:
    lines = ["[sweep]", f'name = "{name}"', f"seeds = {list(seeds)}", "", "[base]"]
    lines += [f"{k} = {json.dumps(v)}" for k, v in TINY.items()]  # TOML's true/false
    if points is None:
        lines += ["", "[grid]", f"theta = {THETAS}"]
    for p in points or []:
        lines += ["", "[[points]]"] + [f"{k} = {v}" for k, v in p.items()]
    path.write_text("\n".join(lines) + "\n")
    return path


def table(folder: Path):
    df = Catalog(folder).frame()
    return df[COMPARED].sort_values("hash").reset_index(drop=True)


# ---------------------------------------------------------------------- sweep files (no cluster)
@pytest.mark.unit
def test_sweep_file_expands_grid_points_and_seeds(tmp_path):
    sw = parse_sweep({"sweep": {"name": "x", "seeds": [1, 2]}, "base": {"scale": 1, "mu": 0.5},
                      "grid": {"theta": [20, 25], "fence_height": [0.17, 0.2]},
                      "points": [{"kn": 1e4}, {"kn": 2e4}]}, out=tmp_path)
    assert len(sw) == 2 * 2 * 2 * 2
    assert set(sw.varied) == {"theta", "fence_height", "kn", "seed"}
    assert all(r.mu == 0.5 for r in sw.runs)
    # a union of grids, with a duplicate config counted once; seeds as a range
    sw = parse_sweep({"sweep": {"seeds": {"from": 3, "count": 2}},
                      "grid": [{"theta": [20, 25]}, {"theta": [25, 30]}]}, out=tmp_path)
    assert len(sw) == 3 * 2 and sorted({r.seed for r in sw.runs}) == [3, 4]
    assert len({r.config_hash() for r in sw.runs}) == len(sw)


@pytest.mark.parametrize("data,parameter", [
    ({"grid": {"theta": [20, 95]}}, "theta"),
    ({"base": {"scale": 0}}, "scale"),
    ({"grid": {"thetaa": [20]}}, "thetaa"),
    ({"grid": {"seed": [1, 2]}}, "grid.seed"),
    ({"sweep": {"seeds": [-1]}}, "seeds"),
    ({"sweep": {"speed": 2}}, "sweep.speed"),
    ({"points": [{"kn": 1e4, "dt": 1e-3}]}, "dt"),
    ({"grid": {"theta": [20]}, "points": [{"theta": 30}]}, "theta"),
])
@pytest.mark.unit
def test_bad_sweep_files_name_the_parameter(data, parameter, tmp_path):
    with pytest.raises(ConfigError) as exc:
        parse_sweep(data, out=tmp_path)
    assert exc.value.parameter == parameter


@pytest.mark.unit
def test_cli_refuses_a_bad_sweep_before_any_work(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[sweep]\nname = "bad"\n[grid]\ntheta = [20, 95]\n')
    code = main(["sweep", str(bad), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1
    assert err.startswith("tiltdem: error: theta:") and "(0, 90) deg" in err
    assert not (tmp_path / "out").exists()
    assert main(["sweep", str(tmp_path / "missing.toml")]) == 2
    good = tiny_toml(tmp_path / "good.toml")
    assert main(["sweep", str(good), "--out", str(tmp_path / "dry"), "--dry-run"]) == 0
    assert "6 runs" in capsys.readouterr().out and not (tmp_path / "dry").exists()


@pytest.mark.unit
def test_run_keys_survive_new_parameters_but_not_changed_defaults():
    cfg = RunConfig.build(theta=25.0, seed=3)
    full = cfg.model_dump(mode="json")
    older = {k: v for k, v in full.items() if k not in ("snapshot_every", "trace_interval")}  # an older tiltdem
    assert key_of_config(older) == run_key(cfg) == key_of_config(json.dumps(full))
    assert run_key(RunConfig.build(theta=25.0, seed=4)) != run_key(cfg)
    assert key_of_config({**full, "dt": 3e-5}) != run_key(cfg)  # an old default that is not today's
    assert key_of_config({**full, "gone": 1}) is None  # a parameter this tiltdem does not know


# ---------------------------------------------------------------------- a sweep on its own local cluster
@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The tiny sweep run straight through on its own local cluster of two workers."""
    root = tmp_path_factory.mktemp("sweeps")
    toml = tiny_toml(root / "tiny.toml")
    t0 = time.perf_counter()
    report = run_sweep(toml, out=root / "ref", workers=2, progress=False, log=lambda m: None)
    return {"root": root, "toml": toml, "folder": root / "ref", "report": report, "seconds": time.perf_counter() - t0}


def test_tiny_sweep_on_a_local_two_worker_cluster(reference):
    r = reference["report"]
    assert (r.total, r.submitted, r.done, r.failed) == (6, 6, 6, 0)
    assert r.counts == {"pending": 0, "running": 0, "done": 6, "failed": 0}
    df = Catalog(reference["folder"]).frame()
    assert len(df["worker"].unique()) == 2  # both workers ran something
    assert set(df["regime"].dropna()) <= {"none", "triggered", "instant"}  # null: undecided
    assert (reference["folder"] / "sweep.toml").read_text() == reference["toml"].read_text()


def test_the_seeds_of_a_point_share_its_initial_state(reference):
    """One stored initial state per point (theta), in the sweep folder; the first run of each point
    was submitted first, so that the others could start from it: each run records the state it
    started from (None: it computed its stages), and every seed of a point has the same n = 0 row."""
    from tiltdem.protocol.initial_states import initial_state_key

    folder = reference["folder"]
    df = Catalog(folder).frame()
    keys = {initial_state_key(RunConfig(**json.loads(c))) for c in df["config"]}
    assert len(keys) == len(THETAS)
    assert sorted(p.name for p in (folder / "initial-states").iterdir()) == sorted(keys)
    shared = df["initial_state"].dropna()
    assert len(shared) >= len(df) - 2 * len(THETAS)  # at most the two first runs computed a point's stages
    for row in df.to_dict("records"):
        started_from = None if pd.isna(row["initial_state"]) else row["initial_state"]
        assert started_from in (None, initial_state_key(RunConfig(**json.loads(row["config"]))))
        assert json.loads(row["summary"])["initial_state"] == started_from
    for _, point in df.groupby("theta"):
        assert point["z0"].nunique(dropna=False) == 1 and point["N_out0"].nunique() == 1


def test_the_same_sweep_again_does_no_work(reference):
    folder = reference["folder"]
    stamps = {p: p.stat().st_mtime_ns for p in (folder / "runs").glob("*/summary.json")}
    before = table(folder)
    r = run_sweep(reference["toml"], out=folder, workers=2, progress=False, log=lambda m: None)
    assert (r.submitted, r.skipped, r.done) == (0, 6, 0)
    assert r.elapsed < 5  # no cluster was started
    assert {p: p.stat().st_mtime_ns for p in (folder / "runs").glob("*/summary.json")} == stamps
    assert table(folder).equals(before)


def test_catalog_says_what_the_run_folders_say(reference):
    folder = reference["folder"]
    df = Catalog(folder).frame(status="done")
    assert len(df) == 6
    assert sorted(p.name for p in (folder / "runs").iterdir()) == sorted(df["hash"])  # no partial folder left
    for row in df.to_dict("records"):
        run = folder / row["folder"]
        assert run.name == row["hash"]
        summary = json.loads((run / "summary.json").read_text())
        assert summary["status"] == "completed" and summary["config_hash"] == row["config_hash"]
        assert run_key(RunConfig(**summary["config"])) == row["hash"]
        for key in ("theta", "seed", "N0", "n_extractions", "steps", "stopped_by", "n_at_r_m", "N_out_at_r_m"):
            assert summary[key] == row[key], key
        assert summary["regime"] == row["regime"] or (summary["regime"] is None and pd.isna(row["regime"]))
        for key in ("z0", "r_m", "z_c", "n_c", "n_s"):
            a, b = summary[key], row[key]
            assert (a is None and b != b) or a == pytest.approx(b), key
        n_rows = len((run / "extractions.csv").read_text().strip().splitlines()) - 1
        assert n_rows == row["n_extractions"] + 1
    # SQL queries from Python
    cat = Catalog(folder)
    assert len(cat.frame(where="theta > ? AND seed = 1", params=(25.0,))) == 1
    assert cat.counts()["done"] == 6


# ---------------------------------------------------------------------- on a shared two-worker cluster
@pytest.fixture(scope="module")
def client(reference):
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, env=dict(WORKER_ENV),
                           dashboard_address=":0", silence_logs=logging.ERROR)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def _worker_threads():
    import numba

    from tiltdem.sweeps.runner import _one_thread

    _one_thread()
    return numba.config.NUMBA_NUM_THREADS, numba.get_num_threads(), os.environ.get("NUMBA_NUM_THREADS")


def test_workers_run_one_numba_thread(client):
    """Numba's config agrees with the worker's environment (a worker that compiles must not fail)."""
    assert set(client.run(_worker_threads).values()) == {(1, 1, "1")}


def test_a_worker_that_imported_numba_before_its_environment_can_compile():
    """What a spawned worker goes through: Numba imported (by the client's __main__) before the nanny
    sets NUMBA_NUM_THREADS=1; then a run that has to compile a kernel (an empty cache)."""
    code = """
import os
os.environ.pop("NUMBA_NUM_THREADS", None)
import numba
os.environ["NUMBA_NUM_THREADS"] = "1"
from tiltdem.sweeps.runner import _one_thread
_one_thread()

@numba.njit
def f(x):
    return x + 1

assert f(1) == 2 and numba.get_num_threads() == 1
print("ok")
"""
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_NUM_THREADS"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=120)
    assert out.returncode == 0 and "ok" in out.stdout, out.stderr[-2000:]


def test_killed_sweep_restarts_to_the_same_catalog(reference, client, tmp_path):
    folder = tmp_path / "killed"
    cmd = [sys.executable, "-m", "tiltdem", "sweep", str(reference["toml"]), "--out", str(folder), "--quiet",
           "--scheduler", client.scheduler.address]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    db = folder / "catalog.sqlite"
    done = 0
    deadline = time.time() + 60
    try:
        while time.time() < deadline and proc.poll() is None:
            if db.exists():
                try:
                    with sqlite3.connect(db, timeout=1) as con:
                        done = con.execute("SELECT COUNT(*) FROM runs WHERE status = 'done'").fetchone()[0]
                except sqlite3.OperationalError:
                    pass
                if done >= 1:
                    break
            time.sleep(0.02)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep's client dies mid-way, like kill -9
        proc.wait()
    assert 1 <= done < 6, proc.stderr.read().decode()
    status = dict(sqlite3.connect(db).execute("SELECT status, COUNT(*) FROM runs GROUP BY status").fetchall())
    assert status.get("done", 0) < 6
    r = run_sweep(reference["toml"], out=folder, client=client, progress=False, log=lambda m: None)
    assert r.counts == {"pending": 0, "running": 0, "done": 6, "failed": 0}
    assert r.submitted + r.skipped <= 6 and r.skipped >= 1  # finished work was not redone
    assert table(folder).equals(table(reference["folder"]))


def test_ctrl_c_puts_running_runs_back_to_pending_and_resumes(reference, client, tmp_path, capsys):
    import threading

    folder = tmp_path / "ctrl-c"
    db = folder / "catalog.sqlite"
    sent = []

    def ctrl_c_after_the_first_run():
        deadline = time.time() + 60
        while time.time() < deadline:
            if db.exists():
                try:
                    with sqlite3.connect(db, timeout=1) as con:
                        done = con.execute("SELECT COUNT(*) FROM runs WHERE status = 'done'").fetchone()[0]
                except sqlite3.OperationalError:
                    done = 0
                if 1 <= done < 6:
                    os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C does
                    sent.append(done)
                    return
            time.sleep(0.02)

    t = threading.Thread(target=ctrl_c_after_the_first_run)
    t.start()
    code = main(["sweep", str(reference["toml"]), "--out", str(folder), "--quiet",
                 "--scheduler", client.scheduler.address])
    t.join()
    assert sent
    assert code == 130
    counts = Catalog(folder).counts()
    assert counts["running"] == 0 and counts["failed"] == 0 and counts["done"] + counts["pending"] == 6
    assert counts["pending"] >= 1
    r = run_sweep(reference["toml"], out=folder, client=client, progress=False, log=lambda m: None)
    assert r.counts["done"] == 6
    assert table(folder).equals(table(reference["folder"]))


def test_a_failing_run_is_recorded_retried_once_and_the_others_finish(reference, client, tmp_path, capsys):
    toml = tiny_toml(tmp_path / "fail.toml", name="fail", points=[{"theta": t} for t in THETAS] + [FAILING], seeds=[1])
    folder = tmp_path / "fail"
    code = main(["sweep", str(toml), "--out", str(folder), "--quiet", "--scheduler", client.scheduler.address])
    assert code == 1  # some runs failed
    df = Catalog(folder).frame()
    bad = df[df["theta"] == 80.0]
    assert len(bad) == 1 and bad["status"].iloc[0] == "failed" and bad["attempts"].iloc[0] == 2
    assert "NumericalInstability" in bad["error"].iloc[0]
    good = df[df["theta"] != 80.0]
    assert len(good) == 2 and (good["status"] == "done").all()
    # done rows are the same as the reference sweep's for the same configs
    ref = table(reference["folder"]).set_index("hash")
    for h in good["hash"]:
        assert h in ref.index
    assert not any(p.name.startswith(bad["hash"].iloc[0]) and ".partial-" not in p.name
                   for p in (folder / "runs").iterdir())  # no finished folder for the failed run
    # a second call leaves failed runs alone; --retry-failed tries again
    r = run_sweep(toml, out=folder, client=client, progress=False, log=lambda m: None)
    assert r.submitted == 0
    r = run_sweep(toml, out=folder, client=client, progress=False, log=lambda m: None, retry_failed=True)
    assert (r.submitted, r.failed) == (1, 1)


def test_catalog_follows_lost_and_orphaned_folders(reference, client, tmp_path):
    import shutil

    folder = tmp_path / "copy"
    shutil.copytree(reference["folder"], folder)
    (folder / "catalog.lock").unlink()
    hashes = sorted(table(folder)["hash"])
    with sqlite3.connect(folder / "catalog.sqlite") as con:  # the client died between rename and commit
        con.execute("UPDATE runs SET status = 'running', attempts = 0 WHERE hash = ?", (hashes[0],))
    shutil.rmtree(folder / "runs" / hashes[1])  # a run folder lost
    (folder / "runs" / f"{hashes[2]}.partial-deadbeef").mkdir()  # a half-written attempt
    r = run_sweep(reference["toml"], out=folder, client=client, progress=False, log=lambda m: None)
    assert (r.submitted, r.done, r.skipped) == (1, 1, 5)
    assert table(folder).equals(table(reference["folder"]))
    assert not list((folder / "runs").glob("*.partial-*"))


def test_a_catalog_from_an_older_tiltdem_is_rekeyed_and_nothing_is_redone(reference, tmp_path):
    """Rows keyed otherwise (an older tiltdem's key, a config without today's newer parameters) are
    matched through their stored config; their run folders keep their names."""
    import shutil

    folder = tmp_path / "old"
    shutil.copytree(reference["folder"], folder)
    (folder / "catalog.lock").unlink()
    with sqlite3.connect(folder / "catalog.sqlite") as con:
        for i, (h, config) in enumerate(con.execute("SELECT hash, config FROM runs").fetchall()):
            old = json.loads(config)
            old.pop("snapshot_every")
            old_key = f"{i:016x}"
            (folder / "runs" / h).rename(folder / "runs" / old_key)
            con.execute("UPDATE runs SET hash = ?, config = ?, folder = ? WHERE hash = ?",
                        (old_key, json.dumps(old), f"runs/{old_key}", h))
    r = run_sweep(reference["toml"], out=folder, workers=1, progress=False, log=lambda m: None)
    assert (r.submitted, r.skipped) == (0, 6)
    assert sorted(Catalog(folder).frame()["hash"]) == sorted(table(reference["folder"])["hash"])


def test_phases_figures_and_catalog_commands(reference, tmp_path, capsys):
    folder = reference["folder"]
    t = phase_table(Catalog(folder).frame())
    assert list(t["theta"]) == THETAS and (t["runs"] == 3).all()
    fr = t[["frac_none", "frac_triggered", "frac_instant", "frac_undecided"]].sum(axis=1)
    assert fr.to_numpy() == pytest.approx(1.0)
    assert main(["phases", str(folder)]) == 0
    assert "frac_triggered" in capsys.readouterr().out
    assert main(["catalog", str(folder)]) == 0
    out = capsys.readouterr().out
    assert "done: 6" in out and "fixed" in out  # each run's protocol is shown
    # every run was submitted with its estimate, and the catalog sets them against the measured times
    df = Catalog(folder).frame()
    assert df["estimate"].notna().all() and (df["estimate"] > 0).all()
    # the first run of each point pays for its stages, the seeds after it start from them
    runs = load_sweep(reference["toml"]).runs
    assert df["estimate"].sum() == pytest.approx(sweep_seconds(runs))
    assert sweep_seconds(runs) < sum(run_seconds(c) for c in runs)
    times = time_table(df)
    assert times["runs"].sum() == 6 and set(times["protocol"]) == {"fixed"}
    assert times["measured"].sum() == pytest.approx(df["wall_time"].sum())
    assert "estimated (at submission) against measured" in out and "measured/estimated" in out
    for fig in ("fig2", "fig6", "fig7", "fig8", "fig9"):
        out = tmp_path / f"{fig}.png"
        assert main([fig, str(folder), "--out", str(out)]) == 0
        assert out.stat().st_size > 5000
    assert main(["fig2", str(tmp_path / "nowhere")]) == 2


@pytest.mark.unit
def test_load_sweep_reads_the_shipped_files():
    shipped = sorted((Path(__file__).parent.parent / "sweeps").glob("*.toml"))
    assert shipped
    for path in shipped:
        sw = load_sweep(path)
        assert len(sw) >= 2 and sw.name == path.stem


def test_a_lost_worker_loses_nothing(reference, client, tmp_path):
    """A worker process killed mid-run: Dask gives its run to another worker (the nanny restarts the
    dead one) and the sweep ends with the reference catalog."""
    import threading

    folder = tmp_path / "lost"
    pids = client.run(os.getpid)  # worker address -> pid
    killed = []

    def kill_first_busy_worker():
        deadline = time.time() + 30
        while time.time() < deadline and not killed:
            busy = [w for w, keys in client.processing().items() if keys]
            if busy and list((folder / "runs").glob("*.partial-*")):
                os.kill(pids[busy[0]], signal.SIGKILL)
                killed.append(busy[0])
            time.sleep(0.05)

    t = threading.Thread(target=kill_first_busy_worker)
    t.start()
    r = run_sweep(reference["toml"], out=folder, client=client, progress=False, log=lambda m: None)
    t.join()
    assert killed
    assert r.counts == {"pending": 0, "running": 0, "done": 6, "failed": 0}
    assert table(folder).equals(table(reference["folder"]))


def test_a_sweep_that_only_changes_threads_finds_its_finished_runs(reference, tmp_path):
    """threads does not change the results, so it is not in the run's key: the finished runs of a
    sweep are found by the same sweep on two threads, also from a catalog keyed as tiltdem 0.1 did
    (every non-default parameter, threads included), rekeyed from its stored configs."""
    import hashlib
    import shutil

    from tiltdem.config import default_values

    folder = tmp_path / "threads"
    shutil.copytree(reference["folder"], folder)
    (folder / "catalog.lock").unlink()
    with sqlite3.connect(folder / "catalog.sqlite") as con:  # as if run on 2 threads by tiltdem 0.1
        for h, config in con.execute("SELECT hash, config FROM runs").fetchall():
            data = {**json.loads(config), "threads": 2}
            changed = {k: v for k, v in data.items() if v != default_values()[k]}
            old_key = hashlib.sha256(json.dumps(changed, sort_keys=True).encode()).hexdigest()[:16]
            con.execute("UPDATE runs SET hash = ?, config = ?, threads = 2 WHERE hash = ?", (old_key, json.dumps(data), h))
    two = tmp_path / "two.toml"
    two.write_text(reference["toml"].read_text().replace("[base]\n", "[base]\nthreads = 2\n"))
    assert {c.threads for c in load_sweep(two).runs} == {2}
    for toml in (two, reference["toml"]):
        r = run_sweep(toml, out=folder, workers=1, progress=False, log=lambda m: None)
        assert (r.submitted, r.skipped) == (0, 6), toml
    assert sorted(Catalog(folder).frame()["hash"]) == sorted(table(reference["folder"])["hash"])


def _never(*args, **kwargs):
    raise AssertionError("a run was submitted that another sweep folder had done")


def test_a_sweep_copies_the_runs_another_sweep_folder_has_done(reference, client, tmp_path, capsys):
    """Sweep folders side by side: a sweep whose runs another folder has done (same config and seed,
    done under this engine) copies them instead of running them; the copies are the runs (summary,
    run.h5, extractions.csv), their summary and catalog row say where they came from, and a run done
    under another engine is not copied. --no-reuse and a refused --reuse folder, in the dry-run."""
    import shutil

    from tiltdem.sweeps.reuse import copy_states, find_runs

    source = tmp_path / "a"
    shutil.copytree(reference["folder"], source)
    (source / "catalog.lock").unlink()
    toml = tiny_toml(tmp_path / "b.toml", name="b", seeds=[1, 2])
    wanted = {run_key(c): c for c in load_sweep(toml).runs}
    assert len(wanted) == 4 and set(wanted) <= set(Catalog(source).hashes(status="done"))
    # the dry-run says which runs it would copy, and costs none of them
    assert main(["sweep", str(toml), "--out", str(tmp_path / "b"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert "4 done in other sweep folders (copied, not run" in out and "none left to run" in out
    assert main(["sweep", str(toml), "--out", str(tmp_path / "b"), "--dry-run", "--no-reuse"]) == 0
    assert "copied" not in capsys.readouterr().out
    assert main(["sweep", str(toml), "--out", str(tmp_path / "b"), "--dry-run", "--reuse", str(tmp_path)]) == 2
    assert "not a sweep folder" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()  # a dry-run writes nothing
    # a run done under another engine is not the run this build would make
    other = next(iter(wanted))
    summary_file = source / "runs" / other / "summary.json"
    summary = json.loads(summary_file.read_text())
    summary_file.write_text(json.dumps({**summary, "engine": "0" * 12}))
    assert other not in find_runs(wanted, [source])
    summary_file.write_text(json.dumps(summary))
    r = run_sweep(toml, out=tmp_path / "b", progress=False, log=lambda m: None, task=_never)
    assert (r.total, r.reused, r.submitted, r.skipped) == (4, 4, 0, 0)
    copied, original = Catalog(tmp_path / "b").frame(), Catalog(source).frame()
    for row in copied.to_dict("records"):
        src = source / "runs" / row["hash"]
        assert row["status"] == "done" and row["worker"] == "reused" and row["reused_from"] == str(src.resolve())
        run = tmp_path / "b" / row["folder"]
        assert json.loads((run / "summary.json").read_text()) == {**json.loads((src / "summary.json").read_text()),
                                                                   "reused_from": str(src.resolve())}
        for name in ("run.h5", "extractions.csv"):
            assert (run / name).read_bytes() == (src / name).read_bytes(), name
        same = original[original["hash"] == row["hash"]].iloc[0]
        for key in ("n_c", "z_c", "z0", "r_m", "regime", "n_extractions", "steps"):
            assert same[key] == row[key] or (pd.isna(same[key]) and pd.isna(row[key])), key
    assert main(["catalog", str(tmp_path / "b")]) == 0
    assert "(4 of them copied from other sweep folders" in capsys.readouterr().out
    # again: nothing to do; without reuse the same sweep into a new folder would run its runs
    assert run_sweep(toml, out=tmp_path / "b", progress=False, log=lambda m: None, task=_never).skipped == 4
    # a copy of a copy keeps where the run was made; a half-made copy (a killed sweep's) and an
    # unfinished run folder in the way are cleared, and a run done under another engine is run here
    first = next(iter(wanted))
    summary_file.write_text(json.dumps({**summary, "engine": "0" * 12}))
    (tmp_path / "e" / "runs" / f".{first}.reuse-dead").mkdir(parents=True)
    (tmp_path / "e" / "runs" / first).mkdir()
    r = run_sweep(toml, out=tmp_path / "e", progress=False, log=lambda m: None, client=client, task=_never,
                  reuse=[tmp_path / "b"])
    assert (r.reused, r.submitted) == (4, 0) and not list((tmp_path / "e" / "runs").glob(".*"))
    assert {json.loads((tmp_path / "e" / "runs" / h / "summary.json").read_text())["reused_from"]
            for h in wanted} == {str((source / "runs" / h).resolve()) for h in wanted}
    r = run_sweep(toml, out=tmp_path / "f", progress=False, log=lambda m: None, client=client, task=_never,
                  reuse=[source])
    assert (r.reused, r.submitted, r.failed) == (3, 1, 1)  # the run of the other engine
    summary_file.write_text(json.dumps(summary))
    r = run_sweep(toml, out=tmp_path / "c", progress=False, log=lambda m: None, task=_never, reuse=False,
                  client=client)
    assert (r.reused, r.submitted, r.failed) == (0, 4, 4)
    assert "another sweep folder had done" in Catalog(tmp_path / "c").frame()["error"].iloc[0]
    # the initial states a sweep lacks are copied from the others
    states = tmp_path / "d" / "initial-states"
    keys = {p.name for p in (source / "initial-states").iterdir()}
    assert copy_states(keys, [source], states) == len(keys) == len(THETAS)
    for key in keys:
        assert (states / key / "checkpoint.npz").read_bytes() == (source / "initial-states" / key / "checkpoint.npz").read_bytes()
    assert copy_states(keys, [source], states) == 0  # stored already
    # a folder of stored stages alone (--stages-only leaves no catalog) is a source of states
    assert main(["sweep", str(toml), "--out", str(tmp_path / "g"), "--stages-only", "--dry-run",
                 "--reuse", str(tmp_path / "d")]) == 0
    assert f"{len(keys)} to copy from other sweep folders, 0 to compute" in capsys.readouterr().out


@pytest.mark.unit
def test_only_points_without_stored_stages_send_a_run_ahead(tmp_path):
    """The first run of a point whose stages are not stored goes first (its seeds then start from
    them); a point whose stages are stored keeps its place in the order asked for."""
    from tiltdem.protocol.initial_states import initial_state_key
    from tiltdem.sweeps.sweep import _ordered

    configs = {run_key(c): c for c in load_sweep(tiny_toml(tmp_path / "t.toml", seeds=[1, 2])).runs}
    a1, a2, b1, b2 = configs  # theta 20 (seeds 1, 2), then theta 30
    assert [configs[h].theta for h in (a1, a2, b1, b2)] == [20.0, 20.0, 30.0, 30.0]
    assert _ordered([a1, a2, b1, b2], configs, "file") == [a1, b1, a2, b2]
    stored = {initial_state_key(configs[a1])}
    assert _ordered([a1, a2, b1, b2], configs, "file", stored=stored) == [b1, a1, a2, b2]


@pytest.mark.unit
def test_an_older_catalog_gets_the_new_columns(tmp_path):
    """A catalog written before stopped_by (and the largest migration, the resume count) existed opens
    with them added, filled from the stored summaries of its done runs."""
    cfg = RunConfig.build(scale=1)
    cat = Catalog(tmp_path)
    cat.add([cfg])
    cat.mark_done(run_key(cfg), {"stopped_by": "avalanche", "resumes": 2}, tmp_path / "runs" / run_key(cfg))
    cat.close()
    new = ("stopped_by", "n_at_r_m", "N_out_at_r_m", "compile_time", "resumes")
    with sqlite3.connect(tmp_path / "catalog.sqlite") as con:
        for column in new:
            con.execute(f'ALTER TABLE runs DROP COLUMN "{column}"')
    cat = Catalog(tmp_path)
    columns = {row[1] for row in cat.db.execute("PRAGMA table_info(runs)")}
    row = cat.row(run_key(cfg))
    cat.close()
    assert set(new) <= columns
    assert (row["resumes"], row["stopped_by"], row["compile_time"]) == (2, "avalanche", None)


@pytest.mark.unit
def test_the_estimate_knows_the_adaptive_interval():
    """The dry-run estimate of an adaptive run: its simulated time, particle-steps / N0 * dt, against
    the mean simulated time of the equivalence studies' runs with the default criterion
    (docs/performance.md; 90 spheres: 17.1 s over 60 seeds, 846 spheres: 79.2 s over 10, at 20 deg)
    within 30 % (the estimate's n_c is the model's, not the runs'), and below the fixed run's."""
    from tiltdem.sweeps.estimate import REFERENCE, run_particle_steps, run_seconds

    for scale, measured in ((1, 17.1), (3, 79.2)):
        cfg = RunConfig(scale=scale, adaptive_interval=True)
        simulated = run_particle_steps(cfg) / cfg.n0 * cfg.dt  # sphere-weighted: a little below
        assert 0.7 * measured < simulated < 1.3 * measured, (scale, simulated)
        assert run_seconds(cfg, REFERENCE) < 0.6 * run_seconds(RunConfig(scale=scale), REFERENCE)


@pytest.mark.unit
def test_the_estimate_of_a_run_without_avalanche_is_the_measured_one():
    """Below 16 deg a run extracts (nearly) every sphere and most of its adaptive intervals run to
    the cap: the estimate's extraction sphere-steps against the mean of the 15 runs of
    benchmarks/results/no_avalanche_s1.jsonl (90 spheres, theta = 10, 12, 14 deg) within 5 % (the
    estimate takes the three angles' mean), the fixed interval's against the same runs' spheres
    left after each extraction times 3 s (2.50e8), and a run capped by max_extractions costed with
    the long intervals too."""
    from tiltdem.sweeps.estimate import run_particle_steps, stage_particle_steps

    results = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "no_avalanche_s1.jsonl"
    rows = [json.loads(line) for line in results.open()]
    measured = sum(r["sphere_steps"] for r in rows) / len(rows)
    left_3s = sum(sum(r["rows"]["N_active"][1:]) for r in rows) / len(rows) * 3.0 / RunConfig().dt

    def extractions(**fields):
        cfg = RunConfig(scale=1, theta=12.0, **fields)
        return run_particle_steps(cfg) - stage_particle_steps(cfg)

    assert 0.95 * measured < extractions(adaptive_interval=True) < 1.05 * measured
    assert 0.95 * left_3s < extractions() < 1.05 * left_3s
    capped = extractions(adaptive_interval=True, max_extractions=40)
    assert capped == pytest.approx(2.0 / RunConfig().dt * sum(90 - k for k in range(1, 41)))


@pytest.mark.unit
def test_the_estimate_learns_from_the_done_runs_of_a_point():
    """The paper's regimes misjudge some points (an instant avalanche at 28 deg, high fences that
    keep every sphere), so a point's done runs cost its other seeds: an instant avalanche (in the
    stages every seed shares) costs nothing once the stages are stored, a pile that kept every sphere
    many times a triggered one; a run of unknown regime teaches nothing, and another point is not
    re-costed. The progress bar's ETA re-costs a point's pending seeds when one of them finishes, and
    measures the machine's speed against what the finished run's outcome costs."""
    from tiltdem.protocol.initial_states import initial_state_key
    from tiltdem.sweeps.estimate import REFERENCE, known_outcomes, run_estimates
    from tiltdem.sweeps.sweep import _Eta

    seed1, seed2 = RunConfig(scale=3, theta=20.0, seed=1), RunConfig(scale=3, theta=20.0, seed=2)
    key = initial_state_key(seed2)
    learnt = known_outcomes([(seed1, "instant", 0), (seed2, None, 3), (seed2, "triggered", float("nan")),
                             (seed2, "triggered", None)])
    assert learnt == {key: [("instant", 0)]}
    assert run_seconds(seed2, REFERENCE, learnt) == pytest.approx(stage_seconds(seed2, REFERENCE))
    assert run_estimates([seed2], REFERENCE, stored={key}, outcomes=learnt) == [pytest.approx(0.0, abs=1e-9)]
    kept = {key: [("none", seed2.n0)]}
    assert run_seconds(seed2, REFERENCE, kept) > 3 * run_seconds(seed2, REFERENCE)  # 4.3x with the fixed interval
    other = RunConfig(scale=3, theta=22.0, seed=2)
    assert run_seconds(other, REFERENCE, learnt) == run_seconds(other, REFERENCE)

    configs = {run_key(c): c for c in (seed1, seed2, other)}
    h1, h2, h3 = configs
    eta = _Eta(configs, list(configs), 1)
    before = dict(eta.est)
    eta.finished(h1, 10.0, {"regime": "instant", "n_extractions": 0})
    assert h1 not in eta.est and before[h2] > 0 and eta.est[h2] == pytest.approx(0.0, abs=1e-9)
    assert eta.est[h3] == before[h3]
    # the speed factor compares the run's wall with what its outcome would have been estimated at
    # (its stages, computed by itself), not with the a-priori triggered estimate
    assert eta.done_est == pytest.approx(stage_seconds(seed1)) and before[h1] > 5 * eta.done_est
    # a seed that only read the stored stages (estimated at nothing) leaves the factor alone
    eta.finished(h2, 1.0, {"regime": "instant", "n_extractions": 0, "initial_state": "stored"})
    assert eta.done_est == pytest.approx(stage_seconds(seed1)) and eta.done_wall == 10.0


@pytest.mark.unit
def test_the_estimate_learns_a_points_interval_from_its_done_runs():
    """The mean adaptive interval was measured at the default stiffness; a soft pile (Figure 9's
    kn = 86.55 N/m, kn/(P d) = 10, the start of the paper's range) rings to the 3 s cap every time.
    A done run's simulated time (less the 4 s of stages) sets its point's mean interval exactly; a
    run without it, or one that made more extractions than this run may (max_extractions), is costed
    as before; the progress bar's ETA learns it from the finished run's summary too."""
    from tiltdem.sweeps.estimate import REFERENCE, known_outcomes, run_particle_steps, stage_particle_steps
    from tiltdem.sweeps.sweep import _Eta

    soft = [RunConfig(scale=3, kn=86.55, adaptive_interval=True, seed=s) for s in (1, 2)]
    n = 80
    learnt = known_outcomes([(soft[0], "triggered", n, 4.0 + n * 2.9)])
    (outcome,) = next(iter(learnt.values()))
    assert outcome == ("triggered", n, pytest.approx(n * 2.9))
    spheres = sum(846 - k for k in range(1, n + 1))
    extraction = run_particle_steps(soft[1], outcome) - stage_particle_steps(soft[1])
    assert extraction == pytest.approx(2.9 / soft[1].dt * spheres)
    without = run_particle_steps(soft[1], ("triggered", n)) - stage_particle_steps(soft[1])
    assert extraction > 2.5 * without  # the default stiffness's quiet intervals: 0.9 s
    capped = soft[1].model_copy(update={"max_extractions": 40})
    assert run_particle_steps(capped, outcome) == run_particle_steps(capped, ("triggered", n))

    configs = {run_key(c): c for c in soft}
    h1, h2 = configs
    eta = _Eta(configs, list(configs), 1)
    eta.finished(h1, 600.0, {"regime": "triggered", "n_extractions": n, "sim_time": 4.0 + n * 2.9})
    assert eta.est[h2] == pytest.approx(run_seconds(soft[1], REFERENCE, learnt) - stage_seconds(soft[1], REFERENCE))


@pytest.mark.unit
def test_runs_estimated_at_nothing_give_no_ratio():
    """Instant avalanches started from stored stages are estimated at 0 s: the end-of-sweep line and
    the catalog's table give no measured/estimated ratio for them (it used to divide by zero)."""
    from tiltdem.sweeps.catalog import time_summary

    df = pd.DataFrame({"hash": ["a", "b"], "status": ["done", "done"], "N0": [846, 846], "regime": ["instant"] * 2,
                       "estimate": [0.0, 0.0], "wall_time": [1.1, 0.9]})
    t = time_table(df)
    assert t["ratio"].isna().all() and t["measured"].sum() == pytest.approx(2.0)
    line = time_summary(t)
    assert "estimated 0 s" in line and "measured 2 s" in line and "measured/estimated" not in line


@pytest.mark.unit
def test_the_dry_run_of_a_resumed_sweep_costs_the_runs_left(tmp_path, capsys, monkeypatch):
    """A sweep folder with done runs: the dry-run says how many are done, lists them as done, and
    costs the runs left, the seeds of a point with a done instant avalanche at nothing but its
    stages."""
    toml = tiny_toml(tmp_path / "t.toml")
    sweep = load_sweep(toml, out=tmp_path / "sw")
    done = next(c for c in sweep.runs if c.theta == 30.0 and c.seed == 1)
    with Catalog(tmp_path / "sw") as catalog:
        catalog.add(sweep.runs)
        catalog.mark_done(run_key(done), {"regime": "instant", "n_extractions": 0, "status": "completed"},
                          tmp_path / "sw" / "runs" / run_key(done))
    slow_calibration(tmp_path, monkeypatch)
    stages = human(stage_seconds(done))
    assert stages.endswith("min")  # the stages alone cost minutes at this rate
    assert main(["sweep", str(toml), "--out", str(tmp_path / "sw"), "--dry-run"]) == 0
    out = capsys.readouterr().out
    assert f"1 done in {tmp_path / 'sw'}" in out and f"for the {len(sweep) - 1} left" in out
    assert f"{run_key(done)}  theta=30.0, seed=1  (N0 = 90, fixed, done)" in out
    seed2 = next(c for c in sweep.runs if c.theta == 30.0 and c.seed == 2)
    assert f"{run_key(seed2)}  theta=30.0, seed=2  (N0 = 90, fixed, ~{stages})" in out  # its stages alone


def slow_calibration(tmp_path, monkeypatch, rate: float = 1e3) -> None:
    """A calibration of this engine at ``rate`` particle-steps/s, so that the tiny sweeps' estimates
    are minutes, not fractions of a second that round to 0."""
    from dataclasses import asdict

    from tiltdem.numerics import engine_fingerprint
    from tiltdem.sweeps.estimate import Calibration

    path = tmp_path / "slow-calibration.json"
    path.write_text(json.dumps(asdict(Calibration(rates={90: rate}, machine="slow", date="d", engine=engine_fingerprint()))))
    monkeypatch.setenv("TILTDEM_CALIBRATION", str(path))


def test_stages_only_stores_every_point_and_knows_its_instant_avalanches(tmp_path, capsys, monkeypatch):
    """`tiltdem sweep FILE --stages-only` stores each point's initial state once (its state.json
    with z_0, N_out(0) and r(0)), lists which points avalanche instantly (at 60 deg the pile leaves
    during the stages), runs nothing else, and the dry-run then costs that point's seeds at nothing
    but reading the state; the sweep's runs start from the stored states, an instant one done at once."""
    from tiltdem.protocol.initial_states import STATE, initial_state_key
    from tiltdem.sweeps.stages import stored_outcomes

    toml = tmp_path / "t.toml"
    tiny_toml(toml)
    toml.write_text(toml.read_text().replace(f"theta = {THETAS}", "theta = [20.0, 60.0]"))
    out = tmp_path / "sw"
    assert main(["sweep", str(toml), "--out", str(out), "--stages-only", "--dry-run"]) == 0
    assert "2 point(s)" in capsys.readouterr().out and not out.exists()  # the dry-run computes nothing
    assert main(["sweep", str(toml), "--out", str(out), "--stages-only", "--workers", "1"]) == 0
    text = capsys.readouterr().out
    assert "2 point(s) with stored stages" in text and "1 of them instant" in text
    assert not (out / "catalog.sqlite").exists() and not (out / "runs").exists()
    sweep = load_sweep(toml, out=out)
    steep = next(c for c in sweep.runs if c.theta == 60.0)
    info = json.loads((out / "initial-states" / initial_state_key(steep) / STATE).read_text())
    assert info["r0"] > steep.avalanche_threshold and info["N_out0"] > 0
    assert stored_outcomes(sweep.runs, out / "initial-states") == {initial_state_key(steep): [("instant", 0)]}
    assert main(["sweep", str(toml), "--out", str(out), "--stages-only", "--dry-run"]) == 0
    assert "2 stored, 0 to compute" in capsys.readouterr().out
    slow_calibration(tmp_path, monkeypatch)  # stages that would cost minutes, so "~0 s" says something
    assert main(["sweep", str(toml), "--out", str(out), "--dry-run"]) == 0
    text = capsys.readouterr().out
    assert f"{run_key(steep)}  theta=60.0, seed=1  (N0 = 90, fixed, ~0 s)" in text
    gentle = next(c for c in sweep.runs if c.theta == 20.0)  # stored, not instant: its extractions cost
    assert f"{run_key(gentle)}  theta=20.0, seed=1  (N0 = 90, fixed, ~0 s)" not in text
    report = run_sweep(sweep, workers=1, progress=False, log=lambda m: None)
    assert report.done == len(sweep)
    df = Catalog(out).frame()
    assert set(df[df.theta == 60.0]["regime"]) == {"instant"}
    assert all(json.loads(js)["initial_state"] for js in df["summary"])  # every run started from a stored state


@pytest.mark.unit
def test_calibration_rates_interpolate_and_fall_back_to_the_reference(tmp_path, monkeypatch):
    """Rates between measured sizes are interpolated in log N0 and held outside them; a calibration
    file measured with another engine, or none, gives the reference with a note saying so."""
    from dataclasses import asdict

    from tiltdem.sweeps.estimate import REFERENCE, Calibration, load_calibration

    cal = Calibration(rates={90: 1e6, 810: 3e6}, machine="m", date="d")
    assert cal.rate(90) == 1e6 and cal.rate(10) == 1e6 and cal.rate(5000) == 3e6
    assert cal.rate(270) == pytest.approx(2e6)  # log 270 is half-way between log 90 and log 810
    path = tmp_path / "cal.json"
    monkeypatch.setenv("TILTDEM_CALIBRATION", str(path))
    assert load_calibration() is REFERENCE  # no file
    path.write_text(json.dumps({**asdict(cal), "engine": "another"}))
    stale = load_calibration()
    assert stale.rates == REFERENCE.rates and "another engine" in stale.notes[0]
    path.write_text("{not json")
    broken = load_calibration()
    assert broken.rates == REFERENCE.rates and "unreadable" in broken.notes[0]


def test_calibrate_measures_this_build_and_the_dry_run_uses_it(tmp_path, monkeypatch, capsys):
    from tiltdem.sweeps.estimate import load_calibration

    monkeypatch.setenv("TILTDEM_CALIBRATION", str(tmp_path / "c" / "cal.json"))
    assert main(["calibrate", "--scales", "0"]) == 2
    assert main(["calibrate", "--scales", "1"]) == 0
    cal = load_calibration()
    assert cal.source == "measured" and list(cal.rates) == [90] and 1e5 < cal.rates[90] < 1e9
    assert main(["sweep", str(tiny_toml(tmp_path / "t.toml")), "--dry-run"]) == 0
    assert "calibration of this machine" in capsys.readouterr().out


# ---------------------------------------------------------------------- interrupted runs continue from their checkpoints
# like TINY, checkpointing after every extraction; a sweep's config may differ in it (it does not change the results)
RESUMED = {**TINY, "theta": 20.0, "seed": 1, "max_extractions": 4, "checkpoint_every": 1}
SAME_RESULTS_EXCEPT = ("wall_time", "compile_time", "resumes", "checkpoints", "checkpoint_time", "config")


class Stop(Exception):
    pass


def _stop_at(n: int, after: float):
    """A progress callback that raises Stop in the interval of extraction n (0: a stage before the first
    extraction), once t > after [s]."""
    def stop(info):
        if info["n"] == n and (info["stage"] == "extract") == (n > 0) and info["t"] > after:
            raise Stop()
    return stop


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """An uninterrupted run of RESUMED (as a sweep writes it), a partial folder of it killed in the
    interval of extraction 3 (its last checkpoint after extraction 2), and one killed while settling."""
    from tiltdem.protocol.experiment import Experiment
    from tiltdem.sweeps.runner import execute_run

    root = tmp_path_factory.mktemp("resume")
    cfg = RunConfig.build(**RESUMED)
    key = run_key(cfg)
    ref = execute_run(cfg.model_dump_json(), str(root / "ref"), key)
    cut = root / "cut"
    with pytest.raises(Stop):  # interval 3 runs from t = 0.5 + 2 * 0.3 s
        Experiment(cfg).run(cut, progress=_stop_at(3, 1.2))
    early = root / "early"
    with pytest.raises(Stop):
        Experiment(cfg).run(early, progress=_stop_at(0, 0.1))
    return {"cfg": cfg, "key": key, "ref": Path(ref["folder"]), "cut": cut, "early": early}


def _same_results(a: Path, b: Path) -> None:
    sa, sb = (json.loads((f / "summary.json").read_text()) for f in (a, b))
    assert {k: v for k, v in sa.items() if k not in SAME_RESULTS_EXCEPT} == \
        {k: v for k, v in sb.items() if k not in SAME_RESULTS_EXCEPT}
    assert (a / "extractions.csv").read_text() == (b / "extractions.csv").read_text()


def test_execute_run_resumes_an_interrupted_partial_bit_for_bit(interrupted, tmp_path, capsys):
    import shutil

    from tiltdem.storage.checkpoint import read_checkpoint_meta
    from tiltdem.sweeps.runner import execute_run

    key = interrupted["key"]
    assert read_checkpoint_meta(interrupted["cut"])["n"] == 2
    runs = tmp_path / "runs"
    shutil.copytree(interrupted["cut"], runs / f"{key}.partial-x")
    cfg = RunConfig.build(**{**RESUMED, "checkpoint_every": 2})  # the sweep's config: same key, another cadence
    assert run_key(cfg) == key
    res = execute_run(cfg.model_dump_json(), str(runs), key)
    assert res["resumed_from"] == f"{key}.partial-x" and res["notes"] == []
    final = runs / key
    assert sorted(p.name for p in runs.iterdir()) == [key]  # the partial became the finished folder
    assert not (final / "attempt.lock").exists() and not (final / "checkpoint.npz").exists()
    summary = json.loads((final / "summary.json").read_text())
    assert summary["resumes"] == res["summary"]["resumes"] == 1 and summary["config"]["checkpoint_every"] == 2
    _same_results(interrupted["ref"], final)
    assert "resumed after extraction 2 (resume 1)" in (final / "run.log").read_text()
    # the catalog counts the resume, and `tiltdem catalog` shows it
    cat = Catalog(tmp_path)
    cat.add([cfg])
    cat.mark_done(key, res["summary"], res["folder"])
    assert cat.row(key)["resumes"] == 1
    cat.close()
    assert main(["catalog", str(tmp_path)]) == 0
    header, row = capsys.readouterr().out.strip().splitlines()[-2:]
    assert row.split()[header.split().index("resumes")] == "1"


def test_a_partial_without_checkpoint_is_started_afresh_and_cleared(interrupted, tmp_path):
    import shutil

    from tiltdem.sweeps.runner import clear_partials, execute_run

    key = interrupted["key"]
    runs = tmp_path / "runs"
    shutil.copytree(interrupted["early"], runs / f"{key}.partial-early")
    res = execute_run(interrupted["cfg"].model_dump_json(), str(runs), key)
    assert res["resumed_from"] is None and res["summary"]["resumes"] == 0
    assert res["notes"] == [f"{key}.partial-early not resumed: no checkpoint; started afresh"]
    assert f"warning: {res['notes'][0]}" in (runs / key / "run.log").read_text()
    _same_results(interrupted["ref"], runs / key)
    assert (runs / f"{key}.partial-early").exists()  # left to the next sweep's start, which clears it
    assert clear_partials(runs) == {"kept": 0, "removed": 1}
    assert sorted(p.name for p in runs.iterdir()) == [key]


def test_partials_held_by_a_live_attempt_are_neither_claimed_nor_cleared(interrupted, tmp_path):
    """At a sweep's start, of a run's partial folders: the one a live attempt holds (its lock) stays,
    the resumable one furthest along stays, the others go; the next attempt continues the free one."""
    import shutil

    from tiltdem.sweeps.runner import clear_partials, execute_run, lock_attempt

    key = interrupted["key"]
    runs = tmp_path / "runs"
    for name in ("live", "a", "b"):
        shutil.copytree(interrupted["cut"], runs / f"{key}.partial-{name}")
    shutil.copytree(interrupted["early"], runs / f"{key}.partial-early")
    (runs / f"{key}.partial-empty").mkdir()
    held = lock_attempt(runs / f"{key}.partial-live")
    try:
        assert lock_attempt(runs / f"{key}.partial-live") is None
        assert clear_partials(runs) == {"kept": 2, "removed": 3}  # live; one of a, b (the same step)
        left = sorted(p.name for p in runs.iterdir())
        assert len(left) == 2 and f"{key}.partial-live" in left
        res = execute_run(interrupted["cfg"].model_dump_json(), str(runs), key)
        assert res["resumed_from"] in (f"{key}.partial-a", f"{key}.partial-b") and res["summary"]["resumes"] == 1
        assert sorted(p.name for p in runs.iterdir()) == sorted([key, f"{key}.partial-live"])
        _same_results(interrupted["ref"], runs / key)
    finally:
        held.close()
    assert clear_partials(runs) == {"kept": 1, "removed": 0}  # free now, and resumable


def test_a_sweep_resumes_the_partial_its_interrupted_run_left(interrupted, client, tmp_path):
    """A run killed inside a sweep: the next `tiltdem sweep` keeps its partial folder and continues it."""
    import shutil

    toml = tiny_toml(tmp_path / "one.toml", name="one", points=[{"theta": 20.0, "max_extractions": 4}], seeds=[1])
    (cfg,) = load_sweep(toml).runs
    assert run_key(cfg) == interrupted["key"]  # the same run, checkpointed every 5 extractions
    folder = tmp_path / "one"
    shutil.copytree(interrupted["cut"], folder / "runs" / f"{interrupted['key']}.partial-killed")
    said = []
    r = run_sweep(toml, out=folder, client=client, progress=False, log=said.append)
    assert r.counts["done"] == 1
    assert any("1 partial run folder(s) kept to resume" in s for s in said)
    assert any(f"resumed from {interrupted['key']}.partial-killed (resume 1)" in s for s in said)
    assert Catalog(folder).row(interrupted["key"])["resumes"] == 1
    _same_results(interrupted["ref"], folder / "runs" / interrupted["key"])


def _damaged_partial(interrupted, folder: Path, damage) -> None:
    """A copy of the interrupted partial in ``folder`` whose checkpoint's arrays (a dict, by name)
    ``damage`` edits in place."""
    import shutil

    import numpy as np

    shutil.copytree(interrupted["cut"], folder)
    with np.load(folder / "checkpoint.npz") as data:
        arrays = {k: data[k] for k in data.files}
    damage(arrays)
    with open(folder / "checkpoint.npz", "wb") as f:
        np.savez(f, **arrays)


def test_a_partial_whose_checkpoint_fails_to_resume_is_removed_and_the_run_started_afresh(interrupted, tmp_path):
    """A checkpoint whose meta looks right (engine, config) but that Experiment.resume refuses (here its
    config does not match its hash): the attempt that took it removes it and starts afresh."""
    import numpy as np

    from tiltdem.sweeps.runner import execute_run

    key = interrupted["key"]

    def wrong_hash(arrays):
        meta = json.loads(str(arrays["meta"]))
        arrays["meta"] = np.array(json.dumps({**meta, "config_hash": "0" * 16}))

    _damaged_partial(interrupted, tmp_path / "runs" / f"{key}.partial-bad", wrong_hash)
    res = execute_run(interrupted["cfg"].model_dump_json(), str(tmp_path / "runs"), key)
    assert res["resumed_from"] is None and res["summary"]["resumes"] == 0
    (note,) = res["notes"]
    assert note.startswith(f"{key}.partial-bad not resumed, removed: ") and "does not match its hash" in note
    assert note.endswith("; started afresh") and "\n" not in note
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [key]
    _same_results(interrupted["ref"], tmp_path / "runs" / key)


def test_a_partial_whose_scene_state_fails_to_load_is_removed_and_the_run_started_afresh(interrupted, tmp_path):
    """A checkpoint whose meta is right but whose scene state the scene refuses (an array missing:
    a ValueError, not a ConfigError) is removed like any unusable one, not retried for ever."""
    from tiltdem.sweeps.runner import execute_run

    key = interrupted["key"]
    _damaged_partial(interrupted, tmp_path / "runs" / f"{key}.partial-bad", lambda arrays: arrays.pop("scene__spheres.vel"))
    res = execute_run(interrupted["cfg"].model_dump_json(), str(tmp_path / "runs"), key)
    assert res["resumed_from"] is None and res["summary"]["resumes"] == 0
    (note,) = res["notes"]
    assert note.startswith(f"{key}.partial-bad not resumed, removed: ") and "spheres.vel" in note
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == [key]
    _same_results(interrupted["ref"], tmp_path / "runs" / key)


@pytest.mark.parametrize("by", ["execute_run", "clear_partials"])
def test_a_completed_partial_left_unrenamed_is_kept_not_run_again(interrupted, tmp_path, by):
    """A worker killed between its run's completion and the rename leaves a completed partial: it is
    renamed into place (by the next attempt, or when a sweep starts), never deleted and run again."""
    import shutil

    from tiltdem.sweeps.runner import clear_partials, execute_run

    key = interrupted["key"]
    runs = tmp_path / "runs"
    shutil.copytree(interrupted["ref"], runs / f"{key}.partial-done")
    before = json.loads((interrupted["ref"] / "summary.json").read_text())
    if by == "execute_run":
        res = execute_run(interrupted["cfg"].model_dump_json(), str(runs), key)
        assert res["summary"] == before and res["notes"] == ["a completed attempt that was not renamed: kept"]
    else:
        assert clear_partials(runs) == {"kept": 1, "removed": 0}
    assert sorted(p.name for p in runs.iterdir()) == [key]
    assert json.loads((runs / key / "summary.json").read_text()) == before  # the same run, not a new one


@pytest.mark.unit
@pytest.mark.parametrize("rates", [[1, 2], {}, {"90": 0}, {"90": -1}, {"90": "fast"}, {"0": 1e6}])
def test_a_broken_calibration_file_falls_back_to_the_reference(rates, tmp_path, monkeypatch):
    """A calibration file with no usable rates (not a table, empty, zero, negative, not a number, N0
    = 0) never breaks a sweep: the reference is used and the note names the file."""
    from tiltdem.numerics import engine_fingerprint
    from tiltdem.sweeps.estimate import REFERENCE, load_calibration

    path = tmp_path / "cal.json"
    path.write_text(json.dumps({"rates": rates, "machine": "m", "date": "d", "engine": engine_fingerprint()}))
    monkeypatch.setenv("TILTDEM_CALIBRATION", str(path))
    cal = load_calibration()
    assert cal.rates == REFERENCE.rates and str(path) in cal.notes[0] and "unreadable" in cal.notes[0]


@pytest.mark.unit
def test_the_adaptive_hint_is_given_only_for_the_interval_it_concerns():
    with pytest.raises(ConfigError) as short:
        parse_sweep({"base": {"interval": 0.2}})  # shorter than rest_min_time + rest_window
    assert "adaptive_interval = false" in str(short.value)
    with pytest.raises(ConfigError) as steep:
        parse_sweep({"base": {"theta": 95}})
    assert steep.value.parameter == "theta" and "adaptive" not in str(steep.value)
    assert not parse_sweep({"base": {"interval": 0.2, "adaptive_interval": False}}).runs[0].adaptive_interval
    assert parse_sweep({"base": {}}).runs[0].adaptive_interval  # the sweeps' default


@pytest.mark.unit
def test_sweeps_let_spheres_sleep_with_the_adaptive_interval_only():
    default = parse_sweep({"base": {}}).runs[0]
    assert default.sleeping and default.protocol_label() == "adaptive+sleeping"
    assert not parse_sweep({"base": {"sleeping": False}}).runs[0].sleeping
    fixed = parse_sweep({"base": {"adaptive_interval": False}}).runs[0]
    assert not fixed.sleeping and fixed.protocol_label() == "fixed"  # the paper's protocol, whole
    assert parse_sweep({"base": {"adaptive_interval": False, "sleeping": True}}).runs[0].sleeping  # if asked
    assert not parse_sweep({"base": {"energy_balance": True}}).runs[0].sleeping  # which refuses it
    grid = parse_sweep({"base": {}, "grid": {"adaptive_interval": [True, False]}}).runs
    assert [(r.adaptive_interval, r.sleeping) for r in grid] == [(True, True), (False, False)]
    with pytest.raises(ConfigError) as fast:
        parse_sweep({"base": {"sleep_speed": 1e-7}})  # a sleeper faster than the rest test allows
    assert "sleeping = false" in str(fast.value)
    with pytest.raises(ConfigError) as tight:
        parse_sweep({"base": {}, "grid": {"rest_speed": [1e-8, 1e-9]}})  # a rest test tighter than sleepers
    assert tight.value.parameter == "sleep_speed" and "sleeping = false" in str(tight.value)
    assert parse_sweep({"base": {"sleeping": False}, "grid": {"rest_speed": [1e-8, 1e-9]}}).runs[1].rest_speed == 1e-9
    with pytest.raises(ConfigError) as other:
        parse_sweep({"base": {"wake_imbalance": 1e-6}})  # wrong whether or not spheres sleep: no hint
    assert other.value.parameter == "wake_imbalance" and "sleeping = false" not in str(other.value)


@pytest.mark.unit
def test_max_extractions_that_stop_a_run_before_its_avalanche_charge_no_avalanche():
    from tiltdem.sweeps.estimate import adaptive_quiet_interval, run_particle_steps, stage_particle_steps

    cfg = RunConfig.build(scale=3, theta=20.0, adaptive_interval=True, max_extractions=4)
    extractions = run_particle_steps(cfg) - stage_particle_steps(cfg)
    per = adaptive_quiet_interval(cfg) / cfg.dt
    assert extractions == pytest.approx(per * sum(cfg.n0 - k for k in range(1, 5)))


@pytest.mark.unit
def test_phases_warn_when_protocols_mix_and_keep_one_on_request(tmp_path, capsys):
    """A sweep folder resumed after the sweep defaults changed holds both protocols at one point (the
    figures share ``cli.sweeps.one_protocol``)."""
    configs = [RunConfig.build(scale=1, theta=20.0, seed=1, adaptive_interval=True),
               RunConfig.build(scale=1, theta=20.0, seed=1, adaptive_interval=True, sleeping=True)]
    with Catalog(tmp_path) as cat:
        cat.add(configs)
        for c, regime in zip(configs, ("triggered", "none")):
            cat.mark_done(run_key(c), {"regime": regime, "n_c": 9 if regime == "triggered" else None}, tmp_path / "x")
    assert main(["phases", str(tmp_path)]) == 0
    out = capsys.readouterr()
    assert "mix protocols (adaptive: 1 runs, adaptive+sleeping: 1 runs)" in out.err
    table = tmp_path / "phases.csv"
    assert main(["phases", str(tmp_path), "--protocol", "adaptive+sleeping", "--csv", str(table)]) == 0
    assert "mix" not in capsys.readouterr().err
    kept = pd.read_csv(table)
    assert kept["runs"].tolist() == [1] and kept["regime"].tolist() == ["none"]
    assert main(["phases", str(tmp_path), "--protocol", "fixed"]) == 2
    assert "no run has protocol 'fixed' (these catalogs have: adaptive, adaptive+sleeping)" in capsys.readouterr().err
