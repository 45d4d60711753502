"""Reading a run folder written by ``tiltdem run``: table, summary, snapshots, frames, trace.

``Run(folder)`` opens ``summary.json`` (or, for a run still going or killed, the config stored in
``run.h5``) and reads lazily from ``run.h5``. Missing, truncated or corrupt files raise
``RunFileError`` with the file and what is wrong, never a bare h5py traceback.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pandas as pd

from ..config import RunConfig
from ..geometry.lattice import Fence, lattice_and_fence


class RunFileError(Exception):
    """A run folder that cannot be read: names the file and the problem."""


@dataclass(frozen=True)
class StateContacts:
    """The touching contacts of a stored state, one row each (``storage.output``: ``contacts``)."""

    kind: np.ndarray  # (M,) int8: 0 sphere-sphere, 1 floor, 2 fence plate
    id1: np.ndarray  # (M,) int32: first sphere's id; -1 for the floor, the plate index for the fence
    id2: np.ndarray  # (M,) int32: the (second) sphere's id
    overlap: np.ndarray  # (M,) [m], >= 0
    normal: np.ndarray  # (M, 3) float32: unit normal from body 1 to the sphere, plane frame
    fn: np.ndarray  # (M,) normal force magnitude [N]
    ft: np.ndarray  # (M,) tangential force magnitude [N]
    sliding: np.ndarray  # (M,) bool: tangential spring at the Coulomb cap (Scene.contacts)

    def __len__(self) -> int:
        return int(self.kind.shape[0])


@dataclass(frozen=True)
class State:
    """The spheres at one instant: a stored snapshot (end of interval n) or a collapse frame."""

    n: int  # extraction whose interval this state belongs to
    t: float  # [s]
    step: int
    kind: str  # "snapshot" or "frame"
    id: np.ndarray  # (N,) stable sphere ids
    position: np.ndarray  # (N, 3) [m], plane frame
    velocity: np.ndarray  # (N, 3) [m/s]
    z: np.ndarray  # (N,) lateral contacts z_i
    E: np.ndarray  # (N,) elastic energy E_i [J]
    inside: np.ndarray | None = None  # (N,) centre within the footprint (snapshots only)
    # None in run files written before these were stored (frames had no spin either)
    spin: np.ndarray | None = None  # (N, 3) [rad/s]
    force: np.ndarray | None = None  # (N, 3) [N] sum of the contact forces at the last step
    torque: np.ndarray | None = None  # (N, 3) [N m] sum of the contact torques at the last step
    contacts: StateContacts | None = None

    @property
    def speed(self) -> np.ndarray:
        return np.linalg.norm(self.velocity, axis=1)


class Run:
    """One run folder. ``table`` (DataFrame of extractions), ``summary``, ``config``, ``fence``,
    ``snapshot_numbers``, ``snapshot(n)``, ``frames()``, ``states()``, ``trace``."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        if not self.folder.is_dir():
            raise RunFileError(f"{self.folder}: no such run folder")
        self.h5_path = self.folder / "run.h5"
        if not self.h5_path.exists():
            raise RunFileError(f"{self.h5_path}: missing (is {self.folder} a tiltdem run folder?)")
        try:
            self._h5 = h5py.File(self.h5_path, "r")
        except OSError as exc:
            raise RunFileError(f"{self.h5_path}: not a readable HDF5 file (truncated or corrupt?): {exc}") from None
        for group in ("extractions", "snapshots", "trace"):
            if group not in self._h5:
                raise RunFileError(f"{self.h5_path}: no '{group}' group: not a tiltdem run file, or damaged")

    def close(self) -> None:
        self._h5.close()

    def __enter__(self) -> "Run":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        s = self.summary
        return f"Run({str(self.folder)!r}: N0 = {s.get('N0')}, theta = {s.get('theta')}, regime = {s.get('regime')})"

    # ------------------------------------------------------------------ metadata
    @cached_property
    def summary(self) -> dict[str, Any]:
        """summary.json; for a run without one (still going, or killed) the summary stored in run.h5
        or, failing that, the config with ``status = "incomplete"``."""
        path = self.folder / "summary.json"
        if path.exists():
            try:
                return json.loads(path.read_text())
            except json.JSONDecodeError as exc:
                raise RunFileError(f"{path}: not valid JSON ({exc})") from None
        if "summary" in self._h5.attrs:
            return json.loads(self._h5.attrs["summary"])
        cfg = self.config
        return {"N0": cfg.n0, "theta": cfg.theta, "scale": cfg.scale, "mu": cfg.mu, "seed": cfg.seed,
                "status": "incomplete", "regime": None, "n_c": None, "n_s": None, "z_c": None,
                "z0": float(self.table["z_mean"].iloc[0]) if len(self.table) else None}

    @cached_property
    def config(self) -> RunConfig:
        try:
            data = json.loads(self._h5.attrs["config"])
        except (KeyError, json.JSONDecodeError) as exc:
            raise RunFileError(f"{self.h5_path}: the stored config is missing or damaged ({exc})") from None
        return RunConfig(**data)

    @cached_property
    def fence(self) -> Fence:
        return lattice_and_fence(self.config)[1]

    @property
    def n0(self) -> int:
        return self.config.n0

    @property
    def d(self) -> float:
        return self.config.diameter

    @property
    def n_c(self) -> int | None:
        return self.summary.get("n_c")

    @property
    def n_s(self) -> int | None:
        return self.summary.get("n_s")

    @property
    def t_onset(self) -> float | None:
        """Time [s] at which extraction n_s, the one that set the avalanche off, began (the end of
        interval n_s - 1; 0 if n_s = 0); None without an avalanche."""
        if self.n_s is None:
            return None
        return float(self.table.loc[self.n_s - 1, "t"]) if self.n_s >= 1 else 0.0

    # ------------------------------------------------------------------ table and trace
    @cached_property
    def table(self) -> pd.DataFrame:
        """One row per extraction n (n = 0: the initial stage); columns of ``storage.output.COLUMNS``."""
        g = self._h5["extractions"]
        try:
            cols = {c: g[c][()] for c in g}
        except OSError as exc:
            raise RunFileError(f"{self.h5_path}: the extraction table cannot be read ({exc})") from None
        lengths = {len(v) for v in cols.values()}
        if len(lengths) > 1:  # killed between two columns: keep the complete rows
            m = min(lengths)
            cols = {c: v[:m] for c, v in cols.items()}
        from ..storage.output import COLUMNS

        order = [c for c in COLUMNS if c in cols] + [c for c in cols if c not in COLUMNS]
        df = pd.DataFrame({c: cols[c] for c in order})
        if "n" in df:
            df = df.set_index("n", drop=False)
            df.index.name = None
        return df

    @cached_property
    def trace(self) -> pd.DataFrame:
        """The trace: t [s], E_kinetic [J], N_active, and for a run with ``energy_balance`` the
        energy terms (``engine.energy.COLUMNS``, J), in that order. Older runs have the first three."""
        g = self._h5["trace"]
        cols = {c: g[c][()] for c in g}
        m = min((len(v) for v in cols.values()), default=0)
        from ..engine.columns import TRACE_COLUMNS

        order = [c for c in TRACE_COLUMNS if c in cols] + [c for c in cols if c not in TRACE_COLUMNS]
        return pd.DataFrame({c: cols[c][:m] for c in order})

    def trace_around_collapse(self, before: float = 3.0, after: float | None = None) -> pd.DataFrame:
        """The trace from ``before`` s ahead of the collapse onset (extraction n_s) to the end
        (or ``after`` s past the onset); empty if there was no avalanche."""
        t_s = self.t_onset
        if t_s is None:
            return self.trace.iloc[0:0]
        tr = self.trace
        keep = tr["t"] >= t_s - before
        if after is not None:
            keep &= tr["t"] <= t_s + after
        return tr[keep].reset_index(drop=True)

    # ------------------------------------------------------------------ states
    @cached_property
    def snapshot_numbers(self) -> list[int]:
        """Extraction numbers n with a stored snapshot, ascending."""
        return sorted(int(self._h5["snapshots"][k].attrs["n"]) for k in self._h5["snapshots"])

    def snapshot(self, n: int) -> State:
        """The stored state at the end of interval n (KeyError listing what is stored if absent)."""
        key = f"n_{int(n):05d}"
        g = self._h5["snapshots"]
        if key not in g:
            have = self.snapshot_numbers
            show = ", ".join(map(str, have[:12])) + (" ..." if len(have) > 12 else "")
            raise KeyError(f"no snapshot at n = {n} in {self.folder} (stored: {show or 'none'})")
        return self._read_state(g[key], "snapshot")

    def _read_state(self, group, kind: str) -> State:
        """A stored snapshot or frame group as a State; RunFileError if it is damaged."""
        def optional(key):
            return group[key][()] if key in group else None

        try:
            contacts = None
            if "contacts" in group:
                c = group["contacts"]
                contacts = StateContacts(*(c[key][()] for key in StateContacts.__dataclass_fields__))
            return State(int(group.attrs["n"]), float(group.attrs["t"]), int(group.attrs["step"]), kind,
                         group["id"][()], group["position"][()], group["velocity"][()], group["z"][()],
                         group["E"][()], group["inside"][()] if kind == "snapshot" else None,
                         optional("spin"), optional("force"), optional("torque"), contacts)
        except (OSError, KeyError) as exc:
            raise RunFileError(f"{self.h5_path}: {kind} {group.name} is damaged ({exc})") from None

    @property
    def frame_count(self) -> int:
        return len(self._h5["frames"]) if "frames" in self._h5 else 0

    def frame(self, k: int) -> State:
        return self._read_state(self._h5["frames"][f"f_{k:06d}"], "frame")

    def frames(self) -> list[State]:
        """The frames kept up to the avalanche (every ``frame_interval``), in time order."""
        return [self.frame(k) for k in range(self.frame_count)]

    def states(self) -> list[State]:
        """Every stored state in time order, as a movie or an export shows the run: the snapshots,
        with the stored collapse frames in place of the intervals they cover, and the snapshot at
        the end of the avalanche's interval; a snapshot and a frame at the same instant count once."""
        frames = self.frames()
        framed = {f.n for f in frames}
        states: list[State] = [self.snapshot(n) for n in self.snapshot_numbers if n not in framed]
        states += frames
        if self.n_c is not None and self.n_c in self.snapshot_numbers:  # the end of the avalanche's interval
            states.append(self.snapshot(self.n_c))
        states.sort(key=lambda s: (s.t, 0 if s.kind == "frame" else 1))
        out: list[State] = []
        for s in states:
            if out and abs(out[-1].t - s.t) < 1e-9:
                continue
            out.append(s)
        return out

    def collapse_frames(self) -> list[State]:
        """Frames from the critical extraction n_s (the collapse onset) on."""
        n_s = self.n_s
        if n_s is None:
            return []
        return [f for f in self.frames() if f.n >= n_s]

    def peak_collapse_frame(self) -> State | None:
        """The collapse frame with the largest kinetic energy: the avalanche in full swing."""
        frames = self.collapse_frames()
        if not frames:
            return None
        return max(frames, key=lambda f: float((f.velocity ** 2).sum()))

    def state_at(self, n: int) -> State:
        """A state to show for extraction n: its snapshot, or at the avalanche (n = n_c) the peak
        collapse frame, since by the end of that interval the spheres have gone."""
        if self.n_c is not None and n == self.n_c:
            frame = self.peak_collapse_frame()
            if frame is not None:
                return frame
        return self.snapshot(n)
