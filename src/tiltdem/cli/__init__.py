"""Command line: thin commands over the Python API; each parses its arguments, calls the API, prints.

    tiltdem run [CONFIG.toml] [--theta 20] [--scale 1] [--seed 1] [--out runs/NAME] ...    (cli.run)
    tiltdem model | fig1 | fig3 | fig4 | fig5 | energy | fields | movie | export RUN ...  (cli.analysis)
    tiltdem sweep | catalog | phases | fig2 | fig6 | fig7 | fig8 | fig9 ...             (cli.sweeps)

Problems are one line on stderr naming the parameter (``cli.errors``). Nothing imports this package.
"""

from __future__ import annotations

import argparse
import os
import sys

from .. import __version__


def _parser() -> argparse.ArgumentParser:
    from . import analysis, run, sweeps  # Dask is a dependency: an ImportError here is a bug to see

    p = argparse.ArgumentParser(prog="tiltdem", description="Tilted granular monolayer: DEM of the extraction experiment.")
    p.add_argument("--version", action="version", version=f"tiltdem {__version__}")
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for family in (run, analysis, sweeps):  # each sets ``handler`` on its parsers
        family.register(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return args.handler(args)
    except BrokenPipeError:  # `tiltdem sweep F --dry-run | head`: the reader left; stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python's flush at exit would fail too
        return 141  # 128 + SIGPIPE, what a shell reports for a command killed by the broken pipe
