"""Sweeps: many runs of the experiment on Dask, with a results catalog, phase tables and figures.

    from tiltdem.sweeps import load_sweep, run_sweep, Catalog
    report = run_sweep("sweeps/fig2b.toml", workers=2)
    df = Catalog(report.folder).frame(status="done")

See docs/sweeps.md.
"""

from .catalog import Catalog, open_frames
from .phases import phase_table
from .spec import Sweep, load_sweep, parse_sweep
from .sweep import SweepReport, run_sweep

__all__ = ["Catalog", "Sweep", "SweepReport", "load_sweep", "open_frames", "parse_sweep", "phase_table", "run_sweep"]
