"""The package's import structure: imports run one way, from the command line down to the kernels,
and importing tiltdem does nothing but define things.

Read from the sources with ``ast`` (no import runs): every ``import`` and ``from ... import`` of a
tiltdem module, also those inside functions (a lazy import is still a dependency) and under
``TYPE_CHECKING``."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import tiltdem

pytestmark = pytest.mark.unit

PACKAGE = Path(tiltdem.__file__).resolve().parent

# The layers, lowest first. A module may import from its own layer and the layers below it, never
# from a layer above. A name stands for a module and everything under it; the longest name that
# fits a module decides its layer, so "tiltdem" stands for the package's __init__ alone: the
# public API (Scene, ContactLaw, __version__), at the engine's level.
LAYERS: list[tuple[str, ...]] = [
    # 0: no tiltdem imports: compile options and the cache guard, exceptions, the paper's model (eqs. 4-7)
    ("tiltdem.numerics", "tiltdem.errors", "tiltdem.model"),
    # 1: physics inputs: the contact law's coefficients and kernels, the lattice and fence, frames
    ("tiltdem.contact", "tiltdem.geometry"),
    # 2: the DEM engine (Scene and its kernels), and the package's public API
    ("tiltdem.engine", "tiltdem"),
    # 3: measurements on a scene: z_i, E_i, the migration ratio and the regime; the GPU ensemble's
    #    step (scenes of the engine stepped together on a device)
    ("tiltdem.measure", "tiltdem.ensemble"),
    # 4: the run file, checkpoints, the run log, the ParaView export (given a Run, never importing analysis)
    ("tiltdem.storage",),
    # 5: the run parameters (RunConfig): built from the contact law and the lattice, used by what runs
    #    or reads a run; the engine, measure and storage know nothing of them
    ("tiltdem.config",),
    # 6: reading run folders and per-sphere fields: needs the run file's layout and the config, never
    #    the experiment that wrote it
    ("tiltdem.analysis",),
    # 7: single-run figures and movies, drawn from what analysis reads
    ("tiltdem.figures",),
    # 8: the experiment (settle, shake, rest, extract) and its progress display
    ("tiltdem.protocol", "tiltdem.progress"),
    # 9: sweeps: specs, the catalog, the Dask runner (runs the protocol), the sweep figures
    ("tiltdem.sweeps",),
    # 10: the command line
    ("tiltdem.cli", "tiltdem.__main__"),
]


def layer_of(module: str) -> int | None:
    best, layer = "", None
    for k, names in enumerate(LAYERS):
        for name in names:
            if (module == name or module.startswith(name + ".")) and len(name) > len(best):
                best, layer = name, k
    return layer


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_module(name: str) -> bool:
    rel = Path(*name.split("."))
    return (PACKAGE.parent / rel).with_suffix(".py").is_file() or (PACKAGE.parent / rel / "__init__.py").is_file()


def tiltdem_imports(source: str, module: str, is_package: bool = False) -> list[tuple[int, str]]:
    """(line, imported tiltdem module) for every import in the ``source`` of ``module``; ``from X
    import y`` counts as the module X.y when that is a module (``from . import energy``), else as X."""
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, a.name) for a in node.names if a.name.split(".")[0] == "tiltdem"]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                source_module = ".".join(base + ([node.module] if node.module else []))
            else:
                source_module = node.module or ""
            if source_module.split(".")[0] != "tiltdem":
                continue
            for alias in node.names:
                sub = f"{source_module}.{alias.name}"
                found.append((node.lineno, sub if is_module(sub) else source_module))
    return found


def imports_of(path: Path) -> list[tuple[int, str]]:
    return tiltdem_imports(path.read_text(), module_name(path), path.name == "__init__.py")


MODULES = sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def test_every_module_has_a_layer():
    missing = [module_name(p) for p in MODULES if layer_of(module_name(p)) is None]
    assert not missing, f"modules not in LAYERS (add them to the table in this test): {missing}"


@pytest.mark.parametrize("path", MODULES, ids=lambda p: module_name(p))
def test_imports_go_down_the_layers(path):
    me = module_name(path)
    mine = layer_of(me)
    upward = [f"line {line}: {target} (layer {layer_of(target)})" for line, target in imports_of(path)
              if (layer_of(target) or 0) > mine]
    assert not upward, f"{me} (layer {mine}) imports from a higher layer: {upward}"


def test_the_check_sees_an_upward_import():
    """The parser itself: a lazy relative import from storage into figures is found, and is upward."""
    source = "import numpy\n\ndef f():\n    from ..figures.movie import MovieFigure\n    from . import output\n"
    imports = tiltdem_imports(source, "tiltdem.storage.vtk")
    assert imports == [(4, "tiltdem.figures.movie"), (5, "tiltdem.storage.output")]
    assert layer_of("tiltdem.figures.movie") > layer_of("tiltdem.storage.vtk") == layer_of("tiltdem.storage.output")
    assert tiltdem_imports("from .. import __version__\n", "tiltdem.protocol.experiment") == [(1, "tiltdem")]
    assert tiltdem_imports("from .engine import loop as L\n", "tiltdem", is_package=True) == [(1, "tiltdem.engine.loop")]


def test_importing_every_module_has_no_side_effects():
    """Importing the whole package leaves Numba's configuration alone and does not touch the kernel
    caches: that is ``numerics.prepare_kernels``'s job, called before the first kernel runs."""
    names = [module_name(p) for p in MODULES if p.stem != "__main__"]  # a __main__ runs the CLI
    code = ("import numba, importlib\n"
            "before = list(numba.config.THREADING_LAYER_PRIORITY)\n"
            f"for name in {names!r}:\n"
            "    importlib.import_module(name)\n"
            "import tiltdem.numerics as N\n"
            "assert list(numba.config.THREADING_LAYER_PRIORITY) == before, numba.config.THREADING_LAYER_PRIORITY\n"
            "assert not N.kernels_prepared(), 'prepare_kernels ran at import'\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
