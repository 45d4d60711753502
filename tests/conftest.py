"""Shared fixtures. Numba kernels are compiled once per process (and cached on disk), so the tests
share compiled state simply by running in one pytest process."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))  # for tests/reference.py

from tiltdem import ContactLaw  # noqa: E402

MASS = 2.93e-3  # kg, the paper's sphere
RADIUS = 0.02  # m


@pytest.fixture(scope="session")
def law() -> ContactLaw:
    """The paper's law: kn = 1e4 N/m, kt = 0.5 kn, e = 0.7, mu = 0.7, rigid walls."""
    return ContactLaw.from_restitution(mass=MASS)


# a shell starts background jobs with SIGINT ignored, and children inherit that: the Ctrl-C tests
# (this process, and the CLIs it starts) need it live, as in a terminal
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# property-based tests: a fixed example sequence in CI (reproducible), fresh random ones elsewhere
if os.environ.get("CI"):
    from hypothesis import settings

    settings.register_profile("ci", derandomize=True)
    settings.load_profile("ci")
