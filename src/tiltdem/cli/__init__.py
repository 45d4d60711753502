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
    except BrokenPipeError:
        if not _stdout_reader_gone():
            raise  # another pipe (a socket, a FIFO given as a file): a real error
        # `tiltdem sweep F --dry-run | head`: the reader of stdout left; stop quietly
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # Python's flush at exit would fail too
        return 141  # 128 + SIGPIPE, what a shell reports for a command killed by the broken pipe


def _stdout_reader_gone() -> bool:
    """True when stdout is a pipe whose reader has closed it (poll reports an error on its write
    end); True also where poll is missing (Windows), where a closed stdout is the likely cause."""
    try:
        import select

        poller = select.poll()
    except (ImportError, AttributeError):
        return True
    try:
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(events & (select.POLLERR | select.POLLHUP) for _, events in poller.poll(0))
    except (OSError, ValueError):
        return False
