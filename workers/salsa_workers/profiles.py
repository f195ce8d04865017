"""The robot profiles (SPEC.md, "Robot profiles"): dataset_schema/robots.toml, the file the
orchestrator's config starts from, compiled into the extension module."""

from __future__ import annotations

import tomllib
from typing import Any

from . import _codec

PROFILES: dict[str, dict[str, Any]] = tomllib.loads(_codec.ROBOT_PROFILES_TOML)
