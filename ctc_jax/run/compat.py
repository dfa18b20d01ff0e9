"""Whether a checkpoint's stored config can resume the current run: the resolved description of a run
(``resolved_config``) and the fields that differ, old -> new (``incompatibilities``)."""

from __future__ import annotations

import dataclasses
import json
from typing import Any

from ctc_jax.sac.config import TrainConfig


FORMAT = 6
"""Bump when the layout of ``TrainState`` changes incompatibly; older checkpoints are refused."""

RESUMABLE_FIELDS = frozenset({
    # None of these shapes the state, so a resume may change them. The budget only decides how far
    # the host runs the same sequence of iterations (keys live in the state); evaluation never
    # touches the train state. The chunk length decides where records and checkpoints fall, and is
    # the pooled training guard's window, so changing it changes the guard from then on. The line
    # search's loop and the env chunk change the physics at most by float32 round-off (closed_form:
    # within MJX's line-search tolerance).
    "train.total_env_steps", "train.iterations_per_chunk", "train.eval_envs",
    "env_config.linesearch", "train.impl.env_chunk",
})

class CheckpointError(ValueError):
  """A checkpoint that cannot resume this run: none there, another config or layout, unreadable."""


def resolved_config(config: TrainConfig, env, num_seeds: int = 1) -> dict[str, Any]:
  """The JSON-able description of a run that a checkpoint must match (see ``check_compatible``)."""
  return json_roundtrip({"format": FORMAT, "env": env.name, "num_seeds": num_seeds,
                          "env_config": dataclasses.asdict(env.config),
                          "train": dataclasses.asdict(config)})


def json_roundtrip(tree: dict[str, Any]) -> dict[str, Any]:
  # Tuples become lists exactly as they will after a save and load, so equal configs compare equal.
  return json.loads(json.dumps(tree))


def _flatten(tree: Any, prefix: str = "") -> dict[str, Any]:
  if not isinstance(tree, dict):
    return {prefix: tree}
  flat = {}
  for key, value in tree.items():
    flat.update(_flatten(value, f"{prefix}.{key}" if prefix else str(key)))
  return flat


MISSING = "<missing>"


def incompatibilities(stored: dict[str, Any], current: dict[str, Any]) -> list[str]:
  """``field: old -> new`` for every field that differs, except ``RESUMABLE_FIELDS``."""
  old, new = _flatten(json_roundtrip(stored)), _flatten(json_roundtrip(current))
  return [f"{name}: {old.get(name, MISSING)!r} -> {new.get(name, MISSING)!r}"
          for name in sorted(set(old) | set(new))
          if name not in RESUMABLE_FIELDS and old.get(name, MISSING) != new.get(name, MISSING)]


def check_compatible(stored: dict[str, Any], current: dict[str, Any], where: str = "checkpoint"):
  """Raises ValueError naming each field (old -> new) in which ``current`` cannot resume ``stored``."""
  if stored.get("format") != current.get("format"):  # another layout: its fields need not compare
    raise CheckpointError(f"{where} was written in format {stored.get('format', MISSING)!r}, this "
                          f"version reads format {current.get('format')!r}: it cannot resume "
                          f"(CHANGELOG.md says what changed)")
  diffs = incompatibilities(stored, current)
  if diffs:
    raise CheckpointError(f"{where} was written with an incompatible config ({len(diffs)} field(s) "
                     f"differ, old -> new): " + "; ".join(diffs))


