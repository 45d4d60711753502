"""Compilation options shared by every Numba kernel.

* ``cache=True``: compiled once per machine, then loaded from disk (``__pycache__``).
* ``error_model="numpy"``: division by zero gives inf/nan instead of raising, so loops stay simple.
* ``fastmath={"contract"}``: only fused multiply-add contraction (about 20 % faster contact loops).
  No reassociation and no NaN/inf assumptions, so the blow-up check still sees NaN, and results are
  bit-identical run to run on the same CPU and Numba version. A CPU without FMA rounds differently
  (last bits), which is why bit-equality is promised per machine, not across machines.

Also here: the guard against stale caches of edited callees and the threading layer's priority,
both applied by ``prepare_kernels()``, the engine fingerprint (which kernel code produced a result),
and the helper that builds one kernel both serial and threaded.

Importing this module (or any of tiltdem) changes nothing: no cache file is touched and Numba's
configuration is left as it is. ``prepare_kernels()`` must run before the first call of any kernel
in the process, because a ``cache=True`` dispatcher loads its cache file, and Numba picks its
threading layer, on that first call. ``Scene.__init__`` calls it (every kernel works on a scene's
arrays), and so do ``protocol.experiment.warm_up_kernels``, the test suite's ``conftest.py`` (for the
tests that call kernels directly) and the benchmarks. It is idempotent and cheap after the first
call (the cache check runs once per process; the threading priority is set again each time, since
``numba.config.reload_config()``, which the sweep's workers call, resets it).
"""

import ast
import hashlib
import os
import types
from functools import lru_cache
from pathlib import Path

import numba
from numba import njit

KERNEL = dict(cache=True, error_model="numpy", fastmath={"contract"})


# folders of the package whose kernels run on a device, not in this engine's CPU build: they have a
# fingerprint of their own (tiltdem.ensemble.kernel.device_fingerprint), so editing them changes
# neither the engine fingerprint nor the CPU kernels' caches
DEVICE_PACKAGES = ("ensemble",)


def kernel_sources(package: Path) -> list[Path]:
    """The package's files that define Numba kernels (they mention ``njit`` or
    ``serial_and_threaded``) and every package file they import, directly or not (a kernel reads
    the globals of the modules it imports, e.g. index constants, and Numba freezes them into the
    compiled code), but those of ``DEVICE_PACKAGES``. Found by reading the sources: no import runs."""
    files = {p.resolve() for p in package.rglob("*.py")
             if "__pycache__" not in p.parts and p.relative_to(package).parts[0] not in DEVICE_PACKAGES}
    todo = [p for p in files if ("njit" in (text := p.read_text())) or "serial_and_threaded" in text]
    found: set[Path] = set()
    while todo:
        path = todo.pop()
        if path in found:
            continue
        found.add(path)
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.ImportFrom) or node.level == 0:
                continue
            base = path.parent
            for _ in range(node.level - 1):
                base = base.parent
            parts = node.module.split(".") if node.module else []
            stems = [base.joinpath(*parts)] if parts else []
            stems += [base.joinpath(*parts, alias.name) for alias in node.names]  # `from . import energy`
            for stem in stems:
                for candidate in (stem.with_suffix(".py"), stem / "__init__.py"):
                    if candidate.resolve() in files:
                        todo.append(candidate.resolve())
    return sorted(found)


def kernel_digest(package: Path) -> str:
    """sha256 (hex) of the kernel sources (``kernel_sources``): each file's path relative to the
    package, then its bytes, in sorted path order."""
    package = package.resolve()
    digest = hashlib.sha256()
    for path in kernel_sources(package):
        digest.update(path.relative_to(package).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


@lru_cache(maxsize=1)
def engine_fingerprint() -> str:
    """The engine of this tiltdem: the first 12 hex digits of ``kernel_digest`` of the package.

    It changes exactly when the compiled kernel code does (not with ``__version__``, nor with the
    CLI or the figures); written in summary.json (``engine``), run.h5 and checkpoints, whose resume
    needs the same engine. Not covered: the Python that drives the kernels (engine/scene.py, the
    protocol), the CPU and the Numba version, which can change bits too."""
    return kernel_digest(Path(__file__).resolve().parent)[:12]


def drop_stale_kernel_caches(package: Path = Path(__file__).resolve().parent) -> bool:
    """Delete the package's Numba cache files if any kernel source changed since they were written.

    Numba checks only the file of each cached function, not the files of the functions it calls
    (a kernel in loop.py keeps running an old copy of a kernel edited in passes.py). A stamp of
    the kernel sources (``kernel_digest``: the kernels' files and what they import) in
    ``__pycache__/kernels.stamp`` catches that; editing the CLI or a figure keeps the caches.
    Returns True if caches were dropped. A read-only installation is left alone (its sources do
    not change), and so are caches that NUMBA_CACHE_DIR puts elsewhere."""
    package = package.resolve()
    digest = kernel_digest(package)
    stamp = package / "__pycache__" / "kernels.stamp"
    try:
        if stamp.is_file() and stamp.read_text() == digest:
            return False
        for cached in (*package.rglob("__pycache__/*.nbi"), *package.rglob("__pycache__/*.nbc")):
            cached.unlink(missing_ok=True)
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        return False
    return True


# Threading layer for the threaded step (``threads`` > 1): GNU OpenMP first. Measured here, 2 threads
# on 2 cores: the pair pass takes 0.54-0.57x the 1-thread time with OpenMP but 0.90x with TBB (whose
# workers do not keep up with a few hundred microseconds of work per region) and 0.8-0.96x with
# Numba's own workqueue, which is 2.5x slower to begin with. An explicit NUMBA_THREADING_LAYER or
# NUMBA_THREADING_LAYER_PRIORITY wins.
THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]

_caches_checked = False


def prepare_kernels() -> None:
    """Make the kernels ready to be called: drop stale caches (``drop_stale_kernel_caches``, once per
    process) and prefer the threading layers of ``THREADING_LAYER_PRIORITY`` unless the environment
    names one. Call it before the first kernel call of the process (see the module's docstring)."""
    global _caches_checked
    if not _caches_checked:
        drop_stale_kernel_caches()
        _caches_checked = True
    if not any(k in os.environ for k in ("NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY")):
        numba.config.THREADING_LAYER_PRIORITY = list(THREADING_LAYER_PRIORITY)


def kernels_prepared() -> bool:
    """Whether ``prepare_kernels`` has run in this process."""
    return _caches_checked


def serial_and_threaded(fn):
    """Two Numba builds of one plain-Python kernel whose main loop is a ``prange``: a serial one
    (``prange`` runs as ``range``: the serial step never enters a parallel region) and a threaded
    one. Numba's cache tells functions apart by qualified name, not by compile flags, so each build
    gets its own name (``<name>_serial``, ``<name>_threaded``)."""
    builds = []
    for suffix, flags in (("_serial", KERNEL), ("_threaded", dict(KERNEL, parallel=True))):
        copy = types.FunctionType(fn.__code__, fn.__globals__, fn.__name__ + suffix, fn.__defaults__, fn.__closure__)
        copy.__qualname__ = fn.__qualname__ + suffix
        copy.__doc__ = fn.__doc__
        copy.__module__ = fn.__module__
        builds.append(njit(**flags)(copy))
    return tuple(builds)
