"""Commands on finished runs: the model, figures 1, 3, 4, 5, movies and ParaView export."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:
    """Add this family's sub-commands to ``tiltdem``'s parser."""
