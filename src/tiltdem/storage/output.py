"""Per-run output: ``summary.json``, ``extractions.csv`` and ``run.h5`` in one run folder.

Written as the run goes, so an interrupted run keeps everything up to its last interval:
each table row is appended and flushed to the CSV and to HDF5 at once; ``summary.json`` is written
atomically (temporary file, then rename) at the end, or with ``status = "interrupted"`` / ``"failed"``.

run.h5 layout:

* attrs: ``config`` (JSON of every field; after a resume, the resumed run's), ``config_hash`` (the run's
  identity, ``RunConfig.config_hash``), ``version``, ``engine`` (``numerics.engine_fingerprint``).
* ``extractions/<column>``: one resizable 1-D dataset per table column (see ``COLUMNS``).
* ``snapshots/n_00012``: ``id`` (int64), ``position`` (m), ``velocity`` (m/s), ``spin`` (rad/s),
  ``z`` (lateral contacts), ``E`` (J), ``inside`` (bool), ``force`` (N) and ``torque`` (N m): the sum
  of the contact forces and torques on each sphere at the last step (gravity and damping not
  included); attrs ``n``, ``t`` (s), ``step``, ``reason``; and the group ``contacts`` (below).
  The sphere count changes from snapshot to snapshot; ``id`` is stable across the run.
* ``frames/f_000123``: frames every ``frame_interval`` of the ``collapse_intervals`` intervals up to
  the avalanche (only written when there is one): ``id``, ``position``, ``velocity``, ``spin``, ``z``,
  ``E``, ``force``, ``torque`` and ``contacts``; attrs ``n`` (the extraction whose interval it is in),
  ``t``, ``step``.
* ``<snapshot or frame>/contacts``: every touching contact at that instant (overlap >= 0, as
  ``Scene.contacts``), one row each: ``kind`` (int8: 0 sphere-sphere, 1 floor, 2 fence plate),
  ``id1`` (int32: the first sphere's id; -1 for the floor, the plate index 0-3 for the fence), ``id2``
  (int32: the sphere's id), ``overlap`` (m), ``normal`` (float32: from body 1 to the sphere, plane
  frame), ``fn`` and
  ``ft`` (N: |normal| and |tangential| force of the last step), ``sliding`` (bool: the tangential
  spring at the Coulomb cap, ``Scene.contacts``). Older run files lack ``force``, ``torque``, the
  frames' ``spin`` and ``contacts``; the reader (``analysis.run``) gives None for them.
* ``trace/t``, ``trace/E_kinetic``, ``trace/N_active``: the kinetic-energy trace, and with
  ``energy_balance`` one dataset per energy term (``engine.energy.COLUMNS``), sampled alike.
* The extraction table's energy columns (``engine.energy.COLUMNS``) are NaN (empty in the CSV)
  unless the run keeps the energy balance.
"""

from __future__ import annotations

import contextlib
import csv
import json
import math
import os
import signal
import threading
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from ..engine.columns import ENERGY_COLUMNS, TRACE_COLUMNS
from ..errors import ConfigError

COLUMNS = ("n", "t", "N_in", "N_out", "r", "z_mean", "E_elastic", "E_kinetic", "extracted_id", "N_active",
           "F_floor", "F_fence", "step", "sphere_steps", "N_asleep") + ENERGY_COLUMNS
INT_COLUMNS = {"n", "N_in", "N_out", "extracted_id", "N_active", "step", "sphere_steps", "N_asleep"}
# per-sphere arrays of a snapshot and a frame, and the columns of their ``contacts`` group
SNAPSHOT_KEYS = ("id", "position", "velocity", "spin", "z", "E", "inside", "force", "torque")
FRAME_KEYS = ("id", "position", "velocity", "spin", "z", "E", "force", "torque")
CONTACT_KEYS = ("kind", "id1", "id2", "overlap", "normal", "fn", "ft", "sliding")
# a state's arrays below this size [bytes] are stored contiguous and uncompressed: a chunked
# (compressed) dataset costs ~2 kB of index in HDF5's default format, more than gzip saves on a
# small array (the HDF5 1.10 format's smaller indexes would need a file that a killed run leaves
# unreadable); larger ones are chunked, gzip level 4 with the byte shuffle
COMPRESS_FROM = 16384


@contextlib.contextmanager
def deferred_interrupt():
    """Hold Ctrl-C (SIGINT) until the block (or, as ``@deferred_interrupt()``, the method) is done, so
    that a row is written to both the CSV and run.h5 or to neither; the KeyboardInterrupt comes
    right after. A no-op outside the main thread
    and where SIGINT is ignored."""
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        yield  # not the main thread, or Ctrl-C ignored anyway (a background job)
        return
    caught = []
    previous = signal.signal(signal.SIGINT, lambda signum, frame: caught.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if caught:
        raise KeyboardInterrupt


def check_writable(folder: Path) -> None:
    """Create ``folder`` and make sure files can be written there; ConfigError('out', ...) if not."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".tiltdem-write-test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as exc:
        raise ConfigError("out", f"cannot write to {folder}: {exc.strerror or exc}") from None


RUN_FILES = ("summary.json", "run.h5", "extractions.csv", "checkpoint.npz", "run.log")


def run_folder_state(folder: Path) -> str:
    """``"absent"`` (missing or empty), ``"run"`` (holds a run's files) or ``"other"`` (holds other files)."""
    if not folder.is_dir():
        return "absent" if not folder.exists() else "other"
    if any((folder / name).exists() for name in RUN_FILES):
        return "run"
    return "other" if any(folder.iterdir()) else "absent"


def run_status(folder: Path) -> str:
    """The ``status`` of a run folder's summary.json (completed, interrupted, failed), or why there is none."""
    try:
        return str(json.loads((folder / "summary.json").read_text()).get("status", "unknown status"))
    except (OSError, ValueError):
        return "no summary: killed, or still running"


def stored_config(folder: Path) -> dict[str, Any]:
    """The config a run folder's run.h5 was started with (its ``config`` attribute); OSError or
    KeyError if the file cannot be read."""
    with h5py.File(folder / "run.h5", "r") as h5:
        return json.loads(h5.attrs["config"])


def run_file_contents(path: Path) -> dict[str, Any]:
    """Every dataset of a run file (``run.h5``) by its path, and every attribute but the summary (its
    times differ from run to run) as ``path@name``: what two runs with the same results share."""
    out: dict[str, Any] = {}
    with h5py.File(path) as h5:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
            for key, value in obj.attrs.items():
                if key != "summary":
                    out[f"{name}@{key}"] = value

        h5.visititems(visit)
        for key, value in h5.attrs.items():
            if key != "summary":
                out[f"@{key}"] = value
    return out


def clear_run_folder(folder: Path) -> None:
    """Delete a run folder and everything in it (figures, movies, ParaView files too); refuses
    (ConfigError) a folder that is not a run folder."""
    import shutil

    state = run_folder_state(folder)
    if state == "other":
        raise ConfigError("out", f"{folder} is not a run folder (no {', '.join(RUN_FILES)}): not clearing it; "
                                 "choose another --out")
    if state == "run":
        try:
            shutil.rmtree(folder)
        except OSError as exc:
            raise ConfigError("out", f"cannot clear {folder}: {exc.strerror or exc}") from None


def write_json_atomic(path: Path, data: dict[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(_jsonable(data), indent=2, sort_keys=False) + "\n")
    os.replace(tmp, path)


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    return x


class RunWriter:
    """Writes one run folder as the run proceeds."""

    def __init__(self, folder: str | Path, config_json: str, config_hash: str, version: str, engine: str):
        self.folder = Path(folder)
        check_writable(self.folder)
        for name in ("summary.json", "extractions.csv", "run.h5"):
            (self.folder / name).unlink(missing_ok=True)
        self._csv_file = open(self.folder / "extractions.csv", "w", newline="")
        self._csv = csv.writer(self._csv_file)
        self._csv.writerow(COLUMNS)
        self._csv_file.flush()
        self.h5 = h5py.File(self.folder / "run.h5", "w")
        self._write_header(config_json, config_hash, version, engine)
        g = self.h5.create_group("extractions")
        for c in COLUMNS:
            g.create_dataset(c, shape=(0,), maxshape=(None,), dtype="i8" if c in INT_COLUMNS else "f8", chunks=(256,))
        t = self.h5.create_group("trace")
        for c, dt in (("t", "f8"), ("E_kinetic", "f8"), ("N_active", "i8")):
            t.create_dataset(c, shape=(0,), maxshape=(None,), dtype=dt, chunks=(4096,))
        self.h5.create_group("snapshots")
        self.h5.create_group("frames")
        self.h5.flush()

    def _write_header(self, config_json: str, config_hash: str, version: str, engine: str) -> None:
        self.h5.attrs["config"] = config_json
        self.h5.attrs["config_hash"] = config_hash
        self.h5.attrs["version"] = version
        self.h5.attrs["engine"] = engine

    @classmethod
    def reopen(cls, folder: str | Path, n_rows: int, t: float, fallback: dict[str, Any] | None = None,
               frames_until_step: int = -1) -> "RunWriter":
        """Continue writing an interrupted run folder from a checkpoint: keep the first ``n_rows``
        table rows, the snapshots of those extractions, the frames of steps up to
        ``frames_until_step`` (those written at an avalanche before the checkpoint; -1: none) and the
        trace up to time ``t`` [s]; drop what was written after the checkpoint (it will be computed
        again, identically). ``fallback`` = {"header": (config_json, config_hash, version, engine),
        "rows": [...]}: the header attrs are rewritten from it (a resume may change the fields that do
        not change the results, e.g. threads), and if run.h5 cannot be opened, it makes a new one."""
        self = cls.__new__(cls)
        self.folder = Path(folder)
        check_writable(self.folder)
        (self.folder / "summary.json").unlink(missing_ok=True)
        try:
            self.h5 = h5py.File(self.folder / "run.h5", "a")
            g = self.h5["extractions"]
            for name in ("snapshots", "frames", "trace"):
                self.h5[name]
        except (OSError, KeyError) as exc:
            if fallback is None:
                raise
            # killed in the middle of an HDF5 write: keep the damaged file aside, start a new one
            # with the checkpoint's rows (the snapshots before the checkpoint are lost)
            if (self.folder / "run.h5").exists():
                os.replace(self.folder / "run.h5", self.folder / "run.h5.damaged")
            fresh = cls(self.folder, *fallback["header"])
            for row in fallback["rows"]:
                fresh.add_row(row)
            fresh.h5.attrs["damaged_before_resume"] = f"{type(exc).__name__}: {exc}"
            return fresh
        if fallback is not None:
            self._write_header(*fallback["header"])
        g = self.h5["extractions"]
        for c in COLUMNS:
            g[c].resize((min(n_rows, g[c].shape[0]),))
        rows = [{c: g[c][k] for c in COLUMNS} for k in range(g["n"].shape[0])]
        last_n = int(rows[-1]["n"]) if rows else -1
        for name in list(self.h5["snapshots"]):
            if int(self.h5["snapshots"][name].attrs["n"]) > last_n:
                del self.h5["snapshots"][name]
        for name in list(self.h5["frames"]):
            if int(self.h5["frames"][name].attrs["step"]) > frames_until_step:
                del self.h5["frames"][name]
        tr = self.h5["trace"]
        keep = int(np.searchsorted(tr["t"][()], t + 1e-9, side="right"))
        for c in tr:
            tr[c].resize((min(keep, tr[c].shape[0]),))
        self.h5.flush()
        self._csv_file = open(self.folder / "extractions.csv", "w", newline="")
        self._csv = csv.writer(self._csv_file)
        self._csv.writerow(COLUMNS)
        for row in rows:
            self._csv.writerow([_fmt(row[c].item() if hasattr(row[c], "item") else row[c]) for c in COLUMNS])
        self._csv_file.flush()
        return self

    @deferred_interrupt()
    def add_row(self, row: dict[str, Any]) -> None:
        """Append a table row; the energy columns a row lacks (no energy balance) are NaN."""
        self._csv.writerow([_fmt(row.get(c, math.nan)) for c in COLUMNS])
        self._csv_file.flush()
        g = self.h5["extractions"]
        for c in COLUMNS:
            ds = g[c]
            ds.resize((ds.shape[0] + 1,))
            ds[-1] = row.get(c, math.nan)
        self.h5.flush()

    @deferred_interrupt()
    def add_trace(self, trace: np.ndarray) -> None:
        """Append rows of the first ``trace.shape[1]`` trace columns (``loop.TRACE_COLUMNS``: t,
        E_kinetic, N_active, then the energy terms); a column's dataset is made on first use."""
        if trace.shape[0] == 0:
            return
        g = self.h5["trace"]
        for k, c in enumerate(TRACE_COLUMNS[:trace.shape[1]]):
            if c not in g:
                g.create_dataset(c, shape=(0,), maxshape=(None,), dtype="f8", chunks=(4096,))
            ds = g[c]
            m = ds.shape[0]
            ds.resize((m + trace.shape[0],))
            ds[m:] = trace[:, k]

    @deferred_interrupt()
    def add_snapshot(self, snap: dict[str, Any]) -> None:
        name = f"n_{int(snap['n']):05d}"
        g = self.h5["snapshots"]
        if name in g:
            return
        _write_state(g.create_group(name), snap, SNAPSHOT_KEYS, ("n", "t", "step", "reason"))
        self.h5.flush()

    @deferred_interrupt()
    def add_frame(self, frame: dict[str, Any]) -> None:
        g = self.h5["frames"]
        _write_state(g.create_group(f"f_{len(g):06d}"), frame, FRAME_KEYS, ("n", "t", "step"))
        self.h5.flush()

    def close(self, summary: dict[str, Any]) -> None:
        try:
            self.h5.attrs["summary"] = json.dumps(_jsonable(summary))
            self.h5.close()
        finally:
            self._csv_file.close()
            write_json_atomic(self.folder / "summary.json", summary)


def _write_state(group, state: dict[str, Any], keys: tuple[str, ...], attrs: tuple[str, ...]) -> None:
    """A snapshot or frame: the sphere arrays ``keys`` (those present), attrs, and ``contacts``
    from the ``contact_*`` arrays (if the state has them)."""
    for key in keys:
        if key in state:
            _dataset(group, key, state[key])
    for key in attrs:
        group.attrs[key] = state[key]
    if "contact_kind" in state:
        c = group.create_group("contacts")
        for key in CONTACT_KEYS:
            _dataset(c, key, state["contact_" + key])


def _dataset(group, key: str, values: np.ndarray) -> None:
    """One array of a state: compressed from ``COMPRESS_FROM`` bytes on, contiguous below."""
    values = np.asarray(values)
    if values.nbytes >= COMPRESS_FROM:
        group.create_dataset(key, data=values, compression="gzip", compression_opts=4, shuffle=True)
    else:
        group.create_dataset(key, data=values)


def _fmt(v: Any) -> str:
    if isinstance(v, (float, np.floating)):
        return "" if not math.isfinite(v) else repr(float(v))
    return str(v)
