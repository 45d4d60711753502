"""The results catalog of a sweep: one SQLite table, one row per run, keyed by a hash of its config.

``<sweep folder>/catalog.sqlite``, table ``runs``:

* ``hash`` (primary key: ``RunConfig.config_hash()``, the run's identity: the hash of the fields that
  change the results and differ from their defaults, which survives new tiltdem parameters and
  ignores ``threads``; rows of a catalog keyed otherwise are re-keyed from their stored configs on
  opening), ``config_hash`` (the same, as in summary.json), ``status`` (``pending``, ``running``,
  ``done``, ``failed``), ``attempts``, ``error`` (the last error, with its traceback's last line),
  ``folder`` (the run folder, relative to the sweep folder), ``worker``, ``submitted``, ``started``,
  ``finished`` (Unix times), ``estimate`` (the run's estimated one-core wall time [s] when it was
  last submitted: ``sweeps.estimate`` with the submitting machine's calibration);
* one column per ``RunConfig`` field (theta, scale, mu, fence_height, kn, interval, seed, ...), so
  any parameter can be queried, and ``config`` (its JSON);
* the summary fields of a finished run: ``N0``, ``z0``, ``z_settle``, ``N_out0``, ``n_c``, ``n_s``,
  ``z_c``, ``r_m``, ``n_at_r_m``, ``N_out_at_r_m``, ``regime`` (NULL: undecided), ``stopped_by``,
  ``n_extractions``, ``steps``, ``sim_time``, ``wall_time``, ``compile_time``, ``version``, ``engine``,
  ``resumes`` (how many times the run continued an interrupted attempt's checkpoint),
  ``reused_from`` (the run folder of another sweep it was copied from, ``sweeps.reuse``; its
  ``worker`` is then ``reused``), and
  ``summary`` (the whole summary.json). A catalog of an older tiltdem gets the new columns on opening,
  filled from its runs' stored summaries (NULL where they lack the field).

Only the sweep's client process writes it (a single writer, holding ``catalog.lock``); every change
is one transaction, so a killed process leaves it consistent. ``Catalog(path).frame()`` gives it as a
pandas DataFrame with the derived columns ``W_d`` (W/d = 8 s), ``P`` and ``kn_Pd``.
"""

from __future__ import annotations

import json
import math
import sqlite3
import time
import typing
from pathlib import Path
from typing import Any, Iterable

import numpy as np

from ..config import RunConfig
from .keys import key_of_config, run_key

STATUSES = ("pending", "running", "done", "failed")
RESULT_COLUMNS = {"N0": "INTEGER", "z0": "REAL", "z_settle": "REAL", "N_out0": "INTEGER", "n_c": "INTEGER",
                  "n_s": "INTEGER", "z_c": "REAL", "r_m": "REAL", "n_at_r_m": "INTEGER", "N_out_at_r_m": "INTEGER",
                  "regime": "TEXT", "stopped_by": "TEXT", "n_extractions": "INTEGER", "steps": "INTEGER",
                  "sim_time": "REAL", "wall_time": "REAL", "compile_time": "REAL", "version": "TEXT",
                  "engine": "TEXT", "initial_state": "TEXT", "resumes": "INTEGER", "backend": "TEXT",
                  "reused_from": "TEXT"}
BOOKKEEPING = {"hash": "TEXT PRIMARY KEY", "config_hash": "TEXT", "status": "TEXT NOT NULL",
               "attempts": "INTEGER NOT NULL DEFAULT 0", "error": "TEXT", "folder": "TEXT", "worker": "TEXT",
               "submitted": "REAL", "started": "REAL", "finished": "REAL", "estimate": "REAL"}


def _sql_type(annotation: Any) -> str:
    args = typing.get_args(annotation) or (annotation,)
    if bool in args:
        return "INTEGER"
    if int in args:
        return "INTEGER"
    if float in args:
        return "REAL"
    return "TEXT"


CONFIG_COLUMNS = {name: _sql_type(f.annotation) for name, f in RunConfig.model_fields.items()}
COLUMNS = {**BOOKKEEPING, **CONFIG_COLUMNS, "config": "TEXT", **RESULT_COLUMNS, "summary": "TEXT"}


def catalog_path(where: str | Path) -> Path:
    """``where`` is a sweep folder or the catalog file itself."""
    p = Path(where)
    return p / "catalog.sqlite" if p.is_dir() or p.suffix != ".sqlite" else p


def hydrostatic_pressure(n0: int, mass: float, gravity: float, theta_deg: float, width: float,
                         diameter: float) -> float:
    """P [Pa]: the weight of the monolayer along the slope, N0 m g sin(theta), carried by the downhill
    cross-section of the layer, W x d (docs/sweeps.md). Numbers or arrays (catalog columns)."""
    return n0 * mass * gravity * np.sin(np.radians(theta_deg)) / (width * diameter)


class Catalog:
    """The catalog of one sweep. ``Catalog(folder)`` opens (and creates) ``folder/catalog.sqlite``."""

    def __init__(self, where: str | Path, create: bool = True):
        self.path = catalog_path(where)
        if not create and not self.path.exists():
            raise FileNotFoundError(f"no catalog at {self.path}")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.root = self.path.parent
        self.db = sqlite3.connect(self.path, timeout=30.0)
        self.db.row_factory = sqlite3.Row
        self._schema()
        self._rekey()

    # ------------------------------------------------------------------ schema
    def _schema(self) -> None:
        cols = ", ".join(f'"{k}" {v}' for k, v in COLUMNS.items())
        with self.db:
            self.db.execute(f"CREATE TABLE IF NOT EXISTS runs ({cols})")
            have = {r[1] for r in self.db.execute("PRAGMA table_info(runs)")}
            added = [k for k in COLUMNS if k not in have]
            for k in added:  # a newer tiltdem with more fields: add their columns
                self.db.execute(f'ALTER TABLE runs ADD COLUMN "{k}" {COLUMNS[k].replace(" PRIMARY KEY", "")}')
            self._fill_from_summaries([k for k in added if k in RESULT_COLUMNS])
            self.db.execute("CREATE INDEX IF NOT EXISTS runs_status ON runs(status)")

    def _fill_from_summaries(self, columns: list[str]) -> None:
        """New summary columns of done runs, from their stored summary.json (NULL where it lacks them)."""
        if not columns:
            return
        for h, text in self.db.execute("SELECT hash, summary FROM runs WHERE summary IS NOT NULL").fetchall():
            summary = json.loads(text)
            sets = ", ".join(f'"{k}" = ?' for k in columns)
            self.db.execute(f"UPDATE runs SET {sets} WHERE hash = ?", (*[summary.get(k) for k in columns], h))

    def _rekey(self) -> None:
        """Give every row the key of its stored config under this tiltdem (a catalog written by a
        tiltdem with other keys or fewer parameters); where two rows now name the same run, keep the
        one that is done."""
        rows = self.db.execute("SELECT hash, status, config FROM runs").fetchall()
        keys = {r["hash"] for r in rows}
        with self.db:
            for r in rows:
                k = key_of_config(r["config"])
                if k is None or k == r["hash"]:
                    continue
                if k in keys:
                    (other,) = self.db.execute("SELECT status FROM runs WHERE hash = ?", (k,)).fetchone()
                    if other == "done" or r["status"] != "done":
                        self.db.execute("DELETE FROM runs WHERE hash = ?", (r["hash"],))
                        keys.discard(r["hash"])
                        continue
                    self.db.execute("DELETE FROM runs WHERE hash = ?", (k,))
                self.db.execute("UPDATE runs SET hash = ? WHERE hash = ?", (k, r["hash"]))
                keys.discard(r["hash"])
                keys.add(k)

    def close(self) -> None:
        self.db.close()

    def __enter__(self) -> "Catalog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ writing (the client only)
    def add(self, configs: Iterable[RunConfig]) -> int:
        """Insert configs not yet in the catalog as pending; return how many were new."""
        names = list(CONFIG_COLUMNS)
        sql = (f'INSERT OR IGNORE INTO runs (hash, config_hash, status, attempts, '
               f'{", ".join(chr(34) + n + chr(34) for n in names)}, config, N0) '
               f'VALUES (?, ?, ?, 0, {", ".join("?" for _ in names)}, ?, ?)')
        rows = []
        for cfg in configs:
            d = cfg.model_dump(mode="json")
            rows.append((run_key(cfg), cfg.config_hash(), "pending", *[d[n] for n in names], cfg.model_dump_json(),
                         cfg.n0))
        with self.db:
            before = self.db.total_changes
            self.db.executemany(sql, rows)
            return self.db.total_changes - before

    def _update(self, h: str, **values: Any) -> None:
        sets = ", ".join(f'"{k}" = ?' for k in values)
        with self.db:
            self.db.execute(f"UPDATE runs SET {sets} WHERE hash = ?", (*values.values(), h))

    def mark_submitted(self, h: str, estimate: float | None = None) -> None:
        self._update(h, submitted=time.time(), estimate=estimate)

    def mark_running(self, h: str) -> None:
        with self.db:
            self.db.execute("UPDATE runs SET status = 'running', started = ? WHERE hash = ? AND status = 'pending'",
                            (time.time(), h))

    def mark_done(self, h: str, summary: dict[str, Any], folder: str | Path, worker: str | None = None,
                  started: float | None = None, finished: float | None = None, attempts: int | None = None) -> None:
        """Record a finished run (its folder already renamed into place); ``attempts`` None: one more."""
        folder = Path(folder)
        try:
            rel = str(folder.resolve().relative_to(self.root.resolve()))
        except ValueError:
            rel = str(folder)
        values = {k: summary.get(k) for k in RESULT_COLUMNS}
        values["config_hash"] = summary.get("config_hash")
        for k in ("z0", "z_settle", "z_c", "r_m", "sim_time", "wall_time"):
            v = values[k]
            values[k] = None if v is None or (isinstance(v, float) and not math.isfinite(v)) else v
        if attempts is None:
            (attempts,) = self.db.execute("SELECT attempts + 1 FROM runs WHERE hash = ?", (h,)).fetchone()
        self._update(h, status="done", error=None, folder=rel, worker=worker, started=started,
                     finished=finished or time.time(), summary=json.dumps(summary), attempts=attempts, **values)

    def mark_failed(self, h: str, error: str, attempts: int, final: bool, worker: str | None = None) -> None:
        """Record an attempt's error; the run goes back to pending if it is to be retried."""
        self._update(h, status="failed" if final else "pending", error=error, attempts=attempts, worker=worker,
                     finished=time.time())

    def mark_pending(self, hashes: Iterable[str]) -> None:
        with self.db:
            self.db.executemany("UPDATE runs SET status = 'pending' WHERE hash = ? AND status = 'running'",
                                [(h,) for h in hashes])

    def reset_failed(self, hashes: Iterable[str] | None = None) -> int:
        """Failed runs back to pending with their attempts reset (``--retry-failed``)."""
        with self.db:
            before = self.db.total_changes
            if hashes is None:
                self.db.execute("UPDATE runs SET status = 'pending', attempts = 0 WHERE status = 'failed'")
            else:
                self.db.executemany("UPDATE runs SET status = 'pending', attempts = 0 WHERE hash = ? AND status = 'failed'",
                                    [(h,) for h in hashes])
            return self.db.total_changes - before

    def reconcile(self, runs_dir: Path) -> dict[str, int]:
        """Make the catalog agree with the run folders, before a sweep starts or resumes:

        * ``running`` rows (left by a killed client) go back to pending;
        * a pending/failed row whose finished folder exists (the client died between the rename and
          its catalog update) is adopted as done from its summary.json;
        * a done row whose folder is gone or unfinished goes back to pending.
        """
        from .runner import read_completed

        counts = {"reset": 0, "adopted": 0, "lost": 0}
        for row in self.db.execute("SELECT hash, status, folder FROM runs").fetchall():
            h, status = row["hash"], row["status"]
            if status == "done":
                folder = self.root / row["folder"] if row["folder"] else runs_dir / h
                if read_completed(folder, h) is None:  # its product is gone: start its count afresh
                    self._update(h, status="pending", attempts=0)
                    counts["lost"] += 1
            elif (summary := read_completed(runs_dir / h, h)) is not None:
                self.mark_done(h, summary, runs_dir / h)
                counts["adopted"] += 1
            elif status == "running":
                self._update(h, status="pending")
                counts["reset"] += 1
        return counts

    # ------------------------------------------------------------------ reading
    def counts(self) -> dict[str, int]:
        out = {s: 0 for s in STATUSES}
        for status, n in self.db.execute("SELECT status, COUNT(*) FROM runs GROUP BY status"):
            out[status] = n
        return out

    def hashes(self, status: str | None = None) -> list[str]:
        if status is None:
            return [r[0] for r in self.db.execute("SELECT hash FROM runs ORDER BY rowid")]
        return [r[0] for r in self.db.execute("SELECT hash FROM runs WHERE status = ? ORDER BY rowid", (status,))]

    def row(self, h: str) -> dict[str, Any] | None:
        r = self.db.execute("SELECT * FROM runs WHERE hash = ?", (h,)).fetchone()
        return None if r is None else dict(r)

    def config(self, h: str) -> RunConfig:
        (text,) = self.db.execute("SELECT config FROM runs WHERE hash = ?", (h,)).fetchone()
        return RunConfig.model_validate_json(text)

    def frame(self, status: str | None = None, where: str | None = None, params: tuple = ()):
        """The catalog as a pandas DataFrame (one row per run), optionally filtered by status or an SQL
        ``where`` clause; with W_d = W/d, P [Pa] and kn_Pd = kn/(P d) added."""
        import pandas as pd

        clauses, args = [], list(params)
        if status is not None:
            clauses.append("status = ?")
            args.insert(0, status)
        if where:
            clauses.append(f"({where})")
        sql = "SELECT * FROM runs" + (" WHERE " + " AND ".join(clauses) if clauses else "") + " ORDER BY rowid"
        df = pd.read_sql_query(sql, self.db, params=args)
        return add_derived(df)


def add_derived(df):
    """Columns the figures use: W_d = 8 s, P (hydrostatic pressure at the bottom) and kn/(P d)."""
    if df.empty:
        for c in ("W_d", "P", "kn_Pd"):
            df[c] = pd_float(df)
        return df
    df["W_d"] = 8 * df["scale"]
    width = df["W_d"] * df["diameter"]
    df["P"] = hydrostatic_pressure(df["N0"], df["mass"], df["gravity"], df["theta"], width, df["diameter"])
    df["kn_Pd"] = df["kn"] / (df["P"] * df["diameter"])
    return df


def pd_float(df):
    import pandas as pd

    return pd.Series([], dtype=float, index=df.index)


def open_frames(paths: Iterable[str | Path], status: str | None = "done"):
    """The done runs of one or more catalogs, concatenated (``sweep`` column: the sweep folder)."""
    import pandas as pd

    frames = []
    for p in paths:
        with Catalog(p, create=False) as cat:
            df = cat.frame(status=status)
        df["sweep"] = str(cat.root)
        frames.append(df)
    return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()


# the columns ``tiltdem catalog`` shows (those the catalog has)
SHOWN_COLUMNS = ("hash", "status", "scale", "N0", "theta", "mu", "fence_height", "kn", "seed", "protocol", "z0", "n_c",
                 "n_s", "z_c", "r_m", "regime", "stopped_by", "estimate", "wall_time", "resumes", "error")


def status_counts(df) -> dict[str, int]:
    """How many runs of a catalog frame are done, failed, pending and running."""
    counts = df["status"].value_counts().to_dict() if not df.empty else {}
    return {k: int(counts.get(k, 0)) for k in ("done", "failed", "pending", "running")}


def protocol_names(df):
    """Each run's protocol in words (``RunConfig.protocol_label``): ``fixed`` (the paper's interval)
    or ``adaptive``, then ``+sleeping`` for sleeping spheres."""
    if "adaptive_interval" not in df:
        return None
    names = df["adaptive_interval"].map(lambda a: "adaptive" if a == 1 else "fixed")
    if "sleeping" in df:
        names = names + df["sleeping"].map(lambda s: "+sleeping" if s == 1 else "")
    return names


def shown_table(df):
    """The ``SHOWN_COLUMNS`` of a catalog frame; a done run without regime (stopped before it could
    decide) shows ``undecided``."""
    df = df.assign(protocol=protocol_names(df)) if "adaptive_interval" in df else df
    shown = df[[c for c in SHOWN_COLUMNS if c in df.columns]].copy()
    if "regime" in shown:
        done = shown["status"] == "done"
        shown.loc[done, "regime"] = shown.loc[done, "regime"].fillna("undecided")
    return shown


def time_table(df):
    """Estimated against measured one-core wall time of the done runs, per N0, protocol and regime:
    columns N0, protocol, regime, runs, estimated [s], measured [s], ratio (measured/estimated). Runs
    with no stored estimate (catalogs of an older tiltdem) are left out; GPU runs are rows of their
    own (protocol "... (gpu wall)"), their wall time being a share of the device's."""
    import pandas as pd

    cols = ["N0", "protocol", "regime", "runs", "estimated", "measured", "ratio"]
    if df.empty or "estimate" not in df:
        return pd.DataFrame(columns=cols)
    done = df[(df["status"] == "done") & df["estimate"].notna() & df["wall_time"].notna()]
    protocol = protocol_names(done) if "adaptive_interval" in done else "fixed"
    done = done.assign(protocol=protocol, regime=done["regime"].fillna("undecided"))
    if "backend" in done:  # a GPU run's wall time is one run's share of a device, not one core's: apart
        gpu = done["backend"].fillna("cpu").str.contains("gpu")
        done.loc[gpu, "protocol"] = done.loc[gpu, "protocol"].astype(str) + " (gpu wall)"
    if done.empty:
        return pd.DataFrame(columns=cols)
    g = done.groupby(["N0", "protocol", "regime"], as_index=False, dropna=False).agg(
        runs=("hash", "size"), estimated=("estimate", "sum"), measured=("wall_time", "sum"))
    g["ratio"] = (g["measured"] / g["estimated"]).where(g["estimated"] > 0)  # none for runs estimated at 0 s
    return g[cols]


def time_summary(t) -> str | None:
    """One line from a ``time_table``: the estimated and measured total one-core time of its runs
    (None: no estimates)."""
    from .estimate import human

    if t.empty:
        return None
    est, meas = float(t["estimated"].sum()), float(t["measured"].sum())
    ratio = f" (measured/estimated = {meas / est:.2f})" if est > 0 else ""  # e.g. instant runs from stored stages
    return (f"time of the {int(t['runs'].sum())} done run(s) with an estimate: estimated {human(est)}, "
            f"measured {human(meas)}{ratio}")
