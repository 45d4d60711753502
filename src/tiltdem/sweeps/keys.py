"""The key of a run in a sweep: its identity, ``RunConfig.config_hash()``.

The hash covers the fields that change the results and differ from their defaults, so it survives
new tiltdem parameters (a finished run does not look new) and ignores ``threads`` and the output
cadences (a sweep that only changes them finds its finished runs). A run recorded with an older
tiltdem, or under an older key, is matched through its stored full config: ``key_of_config(dict)``
fills the fields it lacks with their defaults and hashes it again. If a default itself changes, the
stored value is no longer the default, so the key differs and the run is (rightly) run again.
"""

from __future__ import annotations

import json
from typing import Any

from pydantic import ValidationError

from ..config import RunConfig


def run_key(cfg: RunConfig) -> str:
    """The catalog key of a run: ``cfg.config_hash()``."""
    return cfg.config_hash()


def key_of_config(config: dict[str, Any] | str | None) -> str | None:
    """The key of a stored config (a dict or its JSON), or None if this tiltdem cannot read it."""
    if config is None:
        return None
    try:
        data = json.loads(config) if isinstance(config, str) else dict(config)
        return run_key(RunConfig(**data))
    except (ValueError, TypeError, ValidationError):
        return None
