"""A run's folder: the folder and config of a new run, and what a resume checks before it continues.

Every refusal is a ``ConfigError`` naming the parameter (``out``, ``resume``) in one line. The
checkpoint's identity (tiltdem version, engine, config and its hash) is written by ``checkpoint_identity``
and checked by ``checkpoint_version`` and ``checkpoint_config`` (a resume may change only the fields
that do not change the results).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pydantic import ValidationError

from .. import __version__
from ..config import RunConfig
from ..errors import ConfigError
from ..numerics import engine_fingerprint
from ..storage.checkpoint import CheckpointError, has_checkpoint
from ..storage.output import check_writable, clear_run_folder, run_folder_state, run_status, stored_config


def given(overrides: dict[str, Any] | None) -> dict[str, Any]:
    """The overrides that were given (None means not given)."""
    return {k: v for k, v in (overrides or {}).items() if v is not None}


def new_run(config_file: str | Path | None, overrides: dict[str, Any] | None, out: str | Path | None,
            force: bool = False) -> tuple[RunConfig, Path]:
    """The config (``config_file`` TOML, then the ``overrides`` given) and the folder of a new run (default
    runs/<run_name>), created; refuses a folder that holds a run (unless ``force``: then it is deleted)
    or other files."""
    values = dict(overrides or {})
    cfg = RunConfig.from_toml(config_file, **values) if config_file else RunConfig.build(**values)
    out = Path(out) if out else Path("runs") / cfg.run_name()
    state = run_folder_state(out)
    if state == "run" and not force:
        status = run_status(out)
        resumable = status not in ("completed", "failed") and has_checkpoint(out)
        resume = f"continue it with `tiltdem run --resume {out}`, " if resumable else ""
        raise ConfigError("out", f"{out} holds a run already ({status}): {resume}replace it with --force, or "
                                 "choose another --out")
    if state == "other":
        raise ConfigError("out", f"{out} exists and is not a run folder: choose another --out")
    if force:
        clear_run_folder(out)
    check_writable(out)
    return cfg, out


def check_resumable(folder: Path) -> None:
    """Refuse a folder that is missing, not a run, completed, or without a checkpoint."""
    if not folder.exists():
        raise ConfigError("resume", f"no folder {folder}")
    if run_folder_state(folder) != "run":
        raise ConfigError("resume", f"{folder} is not a run folder (no summary.json, run.h5 or checkpoint.npz)")
    if run_status(folder) == "completed":
        raise ConfigError("resume", f"{folder} is a completed run: nothing to resume")
    if not has_checkpoint(folder):
        raise ConfigError("resume", f"{folder} has no checkpoint: the run stopped before its first one (written after "
                                    f"the initial stage and every checkpoint_every extractions); start it again: "
                                    f"the same command as before, with --force")


def resume_config(folder: Path, config_file: str | Path | None, overrides: dict[str, Any] | None) -> RunConfig | None:
    """The config a resume was given: ``config_file`` (or the run's own, from run.h5) with
    ``overrides``; None when neither is given. OSError or KeyError if run.h5 cannot be read."""
    values = given(overrides)
    if not (config_file or values):
        return None
    base = RunConfig.from_toml(config_file).model_dump() if config_file else stored_config(folder)
    return RunConfig.build(**{**base, **values})


# ---------------------------------------------------------------------- the checkpoint's identity
def checkpoint_identity(cfg: RunConfig) -> dict[str, Any]:
    """What a checkpoint records of who wrote it: tiltdem's version, the engine, the config and its hash."""
    return {"version": __version__, "engine": engine_fingerprint(), "config_hash": cfg.config_hash(),
            "config": cfg.model_dump(mode="json")}


def checkpoint_version(meta: dict[str, Any], folder: Path) -> None:
    """Refuse a checkpoint written by another engine (``numerics.engine_fingerprint``: the kernel
    code; another tiltdem version with the same kernels resumes)."""
    if meta.get("engine") != engine_fingerprint():
        raise CheckpointError(f"{folder}: checkpoint written by engine {meta.get('engine') or 'unknown'} (tiltdem "
                              f"{meta.get('version')}), this is engine {engine_fingerprint()} (tiltdem {__version__}): "
                              "an exact restart needs the same engine; start the run again")


def checkpoint_config(meta: dict[str, Any], folder: Path, config: RunConfig | None) -> RunConfig:
    """The config the resumed run goes on with: the checkpoint's, or ``config`` if given, which must
    have the same identity (``config_hash``: it may change only the fields that do not change the
    results, e.g. threads). Refuses a checkpoint config this tiltdem cannot read or that does not
    match its hash, and a ``config`` of another identity, naming the result fields that differ."""
    try:
        stored = RunConfig(**meta["config"])
    except ValidationError as exc:
        bad = ", ".join(str(e["loc"][0]) for e in exc.errors() if e.get("loc"))
        raise CheckpointError(f"{folder}: the checkpoint's config does not fit this tiltdem (parameters: {bad}): "
                              "written by another build; start the run again") from None
    if stored.config_hash() != meta["config_hash"]:
        raise CheckpointError(f"{folder}: checkpoint's config does not match its hash: damaged, or written by "
                              "a build with other defaults; start the run again")
    if config is None:
        return stored
    if config.config_hash() != stored.config_hash():
        changed = stored.result_differences(config)
        raise CheckpointError(f"{folder}: checkpoint is from another config (differs in: {', '.join(changed)}, "
                              "which change the results); resume without changing them, or start a new run")
    return config
