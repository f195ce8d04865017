"""SPEC.md's bracketed defaults ("`label.rate_hz` [3]", "`removal_grow` [0.05]") against what
`salsa config` prints, the workers' sections included: every default the spec states is the
one the code uses, whichever side of the project holds it."""

from __future__ import annotations

import json
import re

from conftest import ROOT, run_salsa

SPEC = (ROOT / "dataset_schema" / "SPEC.md").read_text()
# `key` [value] or `section.key` [value, ...]; "allowed 5..10" and the like after a comma are
# the range, not the default.
BRACKETED = re.compile(r"`([a-z_][a-z0-9_.]*)` \[([^\]]+)\]")


def numbers(text: str) -> list[float]:
    head = text.split(", allowed")[0]
    return [float(x) for x in re.findall(r"-?\d+(?:\.\d+)?(?:e-?\d+)?", head)]


def lookup(config: dict, key: str) -> list[tuple[str, object]]:
    """Every place of the config a (possibly dotted) key can name: `label.rate_hz` exactly,
    a bare key in whichever section has it."""
    if "." in key:
        section, name = key.split(".", 1)
        value = config.get(section, {}).get(name)
        return [(key, value)] if value is not None else []
    found = []
    for section, keys in config.items():
        if isinstance(keys, dict) and key in keys and not isinstance(keys[key], dict):
            found.append((f"{section}.{key}", keys[key]))
        elif section == "worker":
            found += [(f"worker.{s}.{key}", v[key]) for s, v in keys.items() if key in v]
    return found


def test_every_bracketed_default_in_spec_md_is_the_configs():
    config = json.loads(run_salsa("config", "--json").stdout)
    stated = BRACKETED.findall(SPEC)
    assert len(stated) >= 30, "the pattern no longer finds the spec's defaults"
    problems = []
    for key, text in stated:
        places = lookup(config, key)
        if len(places) != 1:
            problems.append(f"`{key}` [{text}]: {len(places)} places in the config: {places}")
            continue
        where, value = places[0]
        got = [float(v) for v in value] if isinstance(value, list) else [float(value)]
        if got != numbers(text):
            problems.append(f"`{key}` [{text}]: the config's {where} is {value}")
    assert not problems, "\n".join(problems)
