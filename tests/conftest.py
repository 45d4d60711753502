"""Shared fixtures. Numba kernels are compiled once per process (and cached on disk), so the tests
share compiled state simply by running in one pytest process."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import numba
import pytest

sys.path.insert(0, str(Path(__file__).parent))  # for tests/reference.py

from tiltdem import ContactLaw  # noqa: E402
from tiltdem.numerics import prepare_kernels  # noqa: E402

# NUMBA_DISABLE_JIT=1 runs the kernels as plain Python (coverage of kernel code; the unit tier,
# `pytest -m unit`, passes that way too). Tests that need compiled code say so with this mark.
JIT_DISABLED = bool(numba.config.DISABLE_JIT)


def needs_jit(why: str):
    """Skip a test under NUMBA_DISABLE_JIT=1, saying ``why``."""
    return pytest.mark.skipif(JIT_DISABLED, reason=f"needs compiled kernels (NUMBA_DISABLE_JIT=1): {why}")


MASS = 2.93e-3  # kg, the paper's sphere
RADIUS = 0.02  # m

# small real runs for the analysis and figure tests: 90 spheres at 26 deg with 1 s intervals, a
# triggered avalanche at n_c = 6 in ~3 s of wall time; and a still pile stopped after 2 extractions
AVALANCHE = dict(scale=1, theta=26.0, settle_time=0.5, shake_time=0.5, rest_time=0.3, interval=1.0, seed=1,
                 max_extractions=30)
STILL = dict(scale=1, theta=10.0, settle_time=0.2, shake_time=0.2, rest_time=0.1, interval=0.3, max_extractions=2)


# the tests estimate with the reference calibration, never with this machine's (~/.cache) or a
# broken one: a path with no file (tests of calibrate point it elsewhere with monkeypatch)
os.environ["TILTDEM_CALIBRATION"] = str(Path(os.environ.get("TMPDIR", "/tmp")) / f"tiltdem-tests-{os.getpid()}"
                                        / "no-calibration.json")


def pytest_configure(config):
    """Fresh kernel caches and the threading layer's priority before any test calls a kernel (some
    call them directly, without a Scene; numerics.prepare_kernels)."""
    prepare_kernels()


def make_run(tmp_path_factory, name: str, **config) -> Path:
    """A run folder of ``config`` (RunConfig fields) in a fresh temporary folder."""
    from tiltdem.config import RunConfig
    from tiltdem.protocol.experiment import run_experiment

    out = tmp_path_factory.mktemp(name)
    run_experiment(RunConfig.build(**config), out)
    return out


@pytest.fixture(scope="module")
def avalanche_run(tmp_path_factory) -> Path:
    """A run folder of AVALANCHE, one per test module (modules may write figures into it)."""
    return make_run(tmp_path_factory, "avalanche", **AVALANCHE)


@pytest.fixture(scope="module")
def still_run(tmp_path_factory) -> Path:
    """A run folder of STILL, one per test module."""
    return make_run(tmp_path_factory, "still", **STILL)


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
