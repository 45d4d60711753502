"""The Numba cache guard of tiltdem.numerics."""

from __future__ import annotations

from tiltdem.numerics import drop_stale_kernel_caches


def test_stale_kernel_caches_are_dropped_when_any_source_changes(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "engine" / "__pycache__").mkdir(parents=True)
    (pkg / "engine" / "loop.py").write_text("x = 1\n")
    (pkg / "engine" / "passes.py").write_text("y = 1\n")
    cached = [pkg / "engine" / "__pycache__" / name for name in ("loop.run_steps-1.py311.nbi", "loop.run_steps-1.py311.1.nbc")]
    for path in cached:
        path.write_bytes(b"compiled")
    assert drop_stale_kernel_caches(pkg)  # no stamp yet: dropped, stamp written
    assert not any(path.exists() for path in cached)
    for path in cached:
        path.write_bytes(b"compiled")
    assert not drop_stale_kernel_caches(pkg)  # nothing changed: kept
    assert all(path.exists() for path in cached)
    (pkg / "engine" / "passes.py").write_text("y = 2\n")  # a callee in another file changed
    assert drop_stale_kernel_caches(pkg)
    assert not any(path.exists() for path in cached)
