"""The Numba cache guard of tiltdem.numerics."""

from __future__ import annotations

from pathlib import Path

import pytest

import tiltdem
from tiltdem.numerics import drop_stale_kernel_caches, kernel_digest, kernel_sources

pytestmark = pytest.mark.unit


def _package(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "engine" / "__pycache__").mkdir(parents=True)
    (pkg / "engine" / "loop.py").write_text("from numba import njit\nfrom .passes import y\n")
    (pkg / "engine" / "passes.py").write_text("from .constants import K\ny = 1\n")  # a callee, no njit of its own
    (pkg / "engine" / "constants.py").write_text("K = 1\n")
    (pkg / "cli.py").write_text("print('hello')\n")
    cached = [pkg / "engine" / "__pycache__" / name for name in ("loop.run_steps-1.py311.nbi", "loop.run_steps-1.py311.1.nbc")]
    for path in cached:
        path.write_bytes(b"compiled")
    return pkg, cached


def test_stale_kernel_caches_are_dropped_when_any_kernel_source_changes(tmp_path):
    pkg, cached = _package(tmp_path)
    assert drop_stale_kernel_caches(pkg)  # no stamp yet: dropped, stamp written
    assert not any(path.exists() for path in cached)
    for path in cached:
        path.write_bytes(b"compiled")
    assert not drop_stale_kernel_caches(pkg)  # nothing changed: kept
    assert all(path.exists() for path in cached)
    (pkg / "engine" / "constants.py").write_text("K = 2\n")  # what a kernel imports, two files away
    assert drop_stale_kernel_caches(pkg)
    assert not any(path.exists() for path in cached)


def test_editing_the_cli_keeps_the_kernel_caches(tmp_path):
    pkg, cached = _package(tmp_path)
    drop_stale_kernel_caches(pkg)
    for path in cached:
        path.write_bytes(b"compiled")
    (pkg / "cli.py").write_text("print('changed')\n")
    assert not drop_stale_kernel_caches(pkg)
    assert all(path.exists() for path in cached)


def test_the_engine_digest_changes_with_a_kernel_source_only(tmp_path):
    pkg, _ = _package(tmp_path)
    before = kernel_digest(pkg)
    (pkg / "cli.py").write_text("print('changed')\n")
    assert kernel_digest(pkg) == before
    (pkg / "engine" / "constants.py").write_text("K = 2\n")  # what a kernel imports, two files away
    assert kernel_digest(pkg) != before


def test_the_kernel_sources_of_tiltdem():
    """The kernels' files and what they import, not the CLI, figures or storage."""
    pkg = Path(tiltdem.__file__).resolve().parent
    names = {str(p.relative_to(pkg)) for p in kernel_sources(pkg)}
    assert {"engine/loop.py", "engine/passes.py", "engine/forces.py", "contact/law.py", "engine/columns.py",
            "measure/contacts.py", "numerics.py"} <= names
    assert not names & {"cli/run.py", "engine/scene.py", "figures/runs.py", "storage/output.py", "protocol/experiment.py",
                         "protocol/stages.py", "protocol/observers/states.py"}
    assert not any(n.startswith("ensemble/") for n in names)  # the GPU kernels have their own fingerprint


def test_prepare_kernels_checks_the_caches_once_and_sets_the_threading_priority(monkeypatch):
    import numba

    from tiltdem import numerics

    checks = []
    monkeypatch.setattr(numerics, "_caches_checked", False)
    monkeypatch.setattr(numerics, "drop_stale_kernel_caches", lambda: checks.append(1) or False)
    for name in ("NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setattr(numba.config, "THREADING_LAYER_PRIORITY", ["tbb", "omp", "workqueue"])
    numerics.prepare_kernels()
    assert numerics.kernels_prepared() and checks == [1]
    assert numba.config.THREADING_LAYER_PRIORITY == ["omp", "tbb", "workqueue"]
    numba.config.THREADING_LAYER_PRIORITY = ["tbb", "omp", "workqueue"]  # what numba.config.reload_config() does
    numerics.prepare_kernels()
    assert checks == [1]  # the caches once per process
    assert numba.config.THREADING_LAYER_PRIORITY == ["omp", "tbb", "workqueue"]  # the priority every time
    monkeypatch.setenv("NUMBA_THREADING_LAYER_PRIORITY", "workqueue omp tbb")
    numba.config.THREADING_LAYER_PRIORITY = ["workqueue", "omp", "tbb"]
    numerics.prepare_kernels()
    assert numba.config.THREADING_LAYER_PRIORITY == ["workqueue", "omp", "tbb"]  # the user's choice wins
