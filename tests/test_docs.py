"""The examples of the README and docs/ run as written (issue 10, item 6), so the docs cannot rot.

Every fenced code block of README.md and docs/*.md is an example:

* a shell block (no language, ``bash`` or ``sh``): every line is run with bash, in order, in one
  shared folder for the whole session (so later examples see the runs earlier ones made), with
  ``tiltdem`` and ``python`` being this interpreter's; it must exit with status 0;
* a ``python`` block is run with this interpreter in that folder;
* a ``toml`` block is parsed: a sweep file by ``load_sweep``'s parser, anything else as a run config.

An HTML comment on the line before a block says more: ``<!-- docs-test: slow -->`` (only under
``pytest -m slow``), ``<!-- docs-test: skip (why) -->`` (never run; the reason is required),
``<!-- docs-test: file NAME -->`` (the block is written to NAME for later examples),
``<!-- docs-test: setup -->`` (only its ``tiltdem`` commands run: the installs are what CI does),
``<!-- docs-test: expect REGEX -->`` (run, and the block's output must match REGEX: the claims its
comments make).
The README's own set-up block runs its ``tiltdem run``, so the later examples find that run: the
examples depend on the ones before them, so run this file whole (``-k`` on one example fails).
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
ANNOTATION = re.compile(r"<!--\s*docs-test:\s*(\w+)\s*(.*?)\s*-->")


@dataclass
class Block:
    path: Path
    line: int
    language: str
    text: str
    mode: str  # "", "slow", "skip", "file", "setup"
    argument: str

    @property
    def id(self) -> str:
        return f"{self.path.relative_to(ROOT)}:{self.line}"


def blocks(path: Path) -> list[Block]:
    """The fenced code blocks of a markdown file, with their annotations."""
    lines = path.read_text().splitlines()
    found = []
    k = 0
    while k < len(lines):
        m = re.match(r"^```(\w*)\s*$", lines[k])
        if not m:
            k += 1
            continue
        start = k
        end = next(e for e in range(k + 1, len(lines)) if lines[e].startswith("```"))
        before = next((lines[b] for b in range(start - 1, -1, -1) if lines[b].strip()), "")
        note = ANNOTATION.search(before)
        mode, argument = (note.group(1), note.group(2)) if note else ("", "")
        found.append(Block(path, start + 1, m.group(1), "\n".join(lines[start + 1:end]) + "\n", mode, argument))
        k = end + 1
    return found


ALL = [b for path in DOCS for b in blocks(path)]


def _params():
    for b in ALL:
        marks = [pytest.mark.slow] if b.mode == "slow" else []
        yield pytest.param(b, id=b.id, marks=marks)


@pytest.fixture(scope="session")
def workdir(tmp_path_factory):
    """The folder the examples run in: empty but for the repository's sweep files and results."""
    folder = tmp_path_factory.mktemp("docs")
    (folder / "sweeps").symlink_to(ROOT / "sweeps")
    (folder / "results").symlink_to(ROOT / "results")
    return folder


def _env(workdir: Path) -> dict[str, str]:
    """`tiltdem` and `python` on PATH are this interpreter's; the package is the one under test."""
    bindir = workdir / ".bin"
    bindir.mkdir(exist_ok=True)
    for name, target in (("tiltdem", f'exec "{sys.executable}" -m tiltdem "$@"'),
                         ("python", f'exec "{sys.executable}" "$@"')):
        script = bindir / name
        script.write_text(f"#!/bin/sh\n{target}\n")
        script.chmod(0o755)
    env = dict(os.environ)
    env["PATH"] = f"{bindir}{os.pathsep}{env['PATH']}"
    import tiltdem

    env["PYTHONPATH"] = os.pathsep.join([str(Path(tiltdem.__file__).parents[1]), env.get("PYTHONPATH", "")])
    env["MPLBACKEND"] = "Agg"
    return env


def _commands(block: Block) -> list[str]:
    lines = [ln for ln in block.text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if block.mode == "setup":
        parts = [p.strip() for ln in lines for p in ln.split("&&")]
        return [p for p in parts if p.startswith("tiltdem ") or p == "tiltdem"]
    return lines


def test_every_skip_says_why():
    for b in ALL:
        assert b.mode in ("", "slow", "skip", "file", "setup", "expect"), f"{b.id}: unknown docs-test mode {b.mode!r}"
        if b.mode == "skip":
            assert b.argument.strip("() "), f"{b.id}: a skipped example must say why"


def test_the_readme_setup_is_tested():
    setup = [b for b in ALL if b.path.name == "README.md" and "pip install . && tiltdem run" in b.text]
    assert setup and setup[0].mode == "setup"


@pytest.mark.parametrize("block", list(_params()))
def test_example(block: Block, workdir: Path):
    if block.mode == "skip":
        pytest.skip(block.argument)
    if block.mode == "file":
        (workdir / block.argument).write_text(block.text)
        return
    if block.language == "toml":
        _check_toml(block, workdir)
        return
    env = _env(workdir)
    if block.language == "python":
        proc = subprocess.run([sys.executable, "-c", block.text], cwd=workdir, env=env, capture_output=True, text=True,
                              timeout=600)
        assert proc.returncode == 0, f"{block.id}: python example failed:\n{proc.stderr[-3000:]}"
        _check_expectation(block, proc.stdout)
        return
    if block.language not in ("", "bash", "sh"):
        pytest.skip(f"not an example language: {block.language}")
    output = []
    for command in _commands(block):
        if "tiltdem" not in command and not command.startswith(("python", "cut", "ls")):
            continue  # a listing (e.g. a folder tree), not a command
        proc = subprocess.run(["bash", "-c", command], cwd=workdir, env=env, capture_output=True, text=True,
                              timeout=3600, stdin=subprocess.DEVNULL)
        assert proc.returncode == 0, (f"{block.id}: `{command}` exited with {proc.returncode}:\n"
                                      f"{proc.stdout[-1500:]}\n{proc.stderr[-3000:]}")
        output.append(proc.stdout)
    _check_expectation(block, "".join(output))


def _check_expectation(block: Block, output: str) -> None:
    if block.mode == "expect":
        assert re.search(block.argument, output), f"{block.id}: output does not match {block.argument!r}:\n{output[-3000:]}"


def _check_toml(block: Block, workdir: Path) -> None:
    import tomllib

    from tiltdem.config import RunConfig

    data = tomllib.loads(block.text)
    if "sweep" in data or "grid" in data or "points" in data:
        from tiltdem.sweeps.spec import parse_sweep

        parse_sweep(data, source=block.id) if "source" in parse_sweep.__code__.co_varnames else parse_sweep(data)
    else:
        path = workdir / "example.toml"
        path.write_text(block.text)
        RunConfig.from_toml(path)


def test_commands_are_quoted_as_a_shell_would_read_them():
    """A command line of an example must be one a shell can parse (no unbalanced quotes)."""
    for b in ALL:
        if b.language in ("", "bash", "sh") and b.mode != "skip":
            for command in _commands(b):
                shlex.split(command, comments=True)
