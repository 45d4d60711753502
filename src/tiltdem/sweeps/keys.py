"""The key of a run in a sweep: a hash of its full config that survives new tiltdem parameters.

``run_key(cfg)`` is the sha256 (first 16 hex digits) of the sorted JSON of the fields whose value
differs from the field's default. A config is the defaults plus those fields, so the key names the
full config; but unlike ``RunConfig.config_hash()`` (every field), it does not change when a later
tiltdem adds a parameter with a default (which would make every finished run look new). A run
recorded with an older tiltdem is matched through its stored full config: ``key_of_config(dict)``
fills the fields it lacks with their defaults. If a default itself changes, the stored value is
no longer the default, so the key differs and the run is (rightly) run again.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from pydantic import ValidationError

from ..config import RunConfig, default_values


def run_key(cfg: RunConfig) -> str:
    defaults = default_values()
    changed = {k: v for k, v in cfg.model_dump(mode="json").items() if v != defaults.get(k)}
    return hashlib.sha256(json.dumps(changed, sort_keys=True).encode()).hexdigest()[:16]


def key_of_config(config: dict[str, Any] | str | None) -> str | None:
    """The key of a stored config (a dict or its JSON), or None if this tiltdem cannot read it."""
    if config is None:
        return None
    try:
        data = json.loads(config) if isinstance(config, str) else dict(config)
        return run_key(RunConfig(**data))
    except (ValueError, TypeError, ValidationError):
        return None
