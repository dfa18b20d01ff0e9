"""``TrainConfig``: the run's scale (envs, budget, chunks, evaluation, seed) and one of each part
of the learner (ctc_jax/sac/parts.py: SAC, dual, guard, implementation). The parts share no field
name, so flat names (the CLI's options, ``TrainConfig.of``, ``replace``) say where each value goes."""

from __future__ import annotations

import dataclasses
from typing import Annotated, Any

import tyro

from ctc_jax.sac.parts import (  # noqa: F401 - the parts' names are the config's
    DUAL_ESTIMATORS, EVAL_TIME_ACTIONS, FLAT_GROUP, PARTS, TRAIN_BUDGET_GUARDS, UPDATE_PASSES, DualConfig,
    GuardConfig, ImplConfig, MaybeBool, MaybeFloat, MaybeInt, MaybeStr, SACConfig, json_fields)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """The run's scale; the env supplies δ, Δ and the mode."""

  num_envs: int = 64
  """Envs stepped in parallel."""
  total_env_steps: int = 1_000_000
  """Budget of env steps (decisions)."""
  iterations_per_chunk: int = 1000
  """Iterations per record and checkpoint."""
  eval_envs: int = 16
  """Episodes per evaluation."""
  deterministic_envs: tyro.conf.Suppress[int] = 0
  """The last this many envs act with the deployed policy: an online evaluation, and the dual then
  holds the budget for both groups (it sees the shorter pooled decision time)."""
  eval_time_action: tyro.conf.Suppress[str] = "tanh_mean"
  """The deployed time action: ``tanh_mean`` (tanh of the mean, like the torques) or ``expected``
  (the stochastic policy's expected δ)."""
  seed: int = 0
  """Seed of the run."""
  sac: Annotated[tyro.conf.OmitArgPrefixes[SACConfig], FLAT_GROUP] = dataclasses.field(default_factory=SACConfig)
  dual: Annotated[tyro.conf.OmitArgPrefixes[DualConfig], FLAT_GROUP] = dataclasses.field(default_factory=DualConfig)
  guard: Annotated[tyro.conf.OmitArgPrefixes[GuardConfig], FLAT_GROUP] = dataclasses.field(default_factory=GuardConfig)
  impl: Annotated[tyro.conf.OmitArgPrefixes[ImplConfig], FLAT_GROUP] = dataclasses.field(default_factory=ImplConfig)

  @classmethod
  def of(cls, **values: Any) -> "TrainConfig":
    """A config from flat field names (``TrainConfig.of(num_envs=256, batch_size=512)``); a part
    may also come whole (``sac=SACConfig(...)``, or its JSON dict)."""
    return cls().replace(**values)

  def replace(self, **values: Any) -> "TrainConfig":
    """This config with the flat fields in ``values`` replaced (see ``of``); TypeError names a
    field that no part has."""
    own = {f.name for f in dataclasses.fields(self)} - set(PARTS)
    parts = {name: getattr(self, name) for name in PARTS}
    top, per_part = {}, {name: {} for name in PARTS}
    for key, value in values.items():
      value = tuple(value) if isinstance(value, list) else value
      if key in PARTS:
        parts[key] = value if isinstance(value, PARTS[key]) else PARTS[key](**json_fields(PARTS[key], value))
      elif key in own:
        top[key] = value
      else:
        part = next((p for p, c in PARTS.items() if key in c.__dataclass_fields__), None)
        if part is None:
          raise TypeError(f"TrainConfig has no field {key!r}")
        per_part[part][key] = value
    return dataclasses.replace(self, **top, **{p: dataclasses.replace(parts[p], **per_part[p]) for p in PARTS})

  @classmethod
  def from_json(cls, tree: dict) -> "TrainConfig":
    """A config from its saved JSON form (``dataclasses.asdict``), or from flat field names (the
    committed records of experiments/paper); keys that no part has are dropped."""
    known = {f.name for f in dataclasses.fields(cls)} | {n for c in PARTS.values() for n in c.__dataclass_fields__}
    return cls.of(**{k: v for k, v in tree.items() if k in known})

  def flat(self) -> dict[str, Any]:
    """Every field by its flat name, the parts' fields included."""
    out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in PARTS}
    for name in PARTS:
      out.update(dataclasses.asdict(getattr(self, name)))
    return out

  @property
  def iterations(self) -> int:
    """Iterations in the whole budget (rounded down to whole iterations)."""
    return self.total_env_steps // self.num_envs

  @property
  def trained_env_steps(self) -> int:
    """Env steps the budget trains: ``total_env_steps`` rounded down to whole iterations."""
    return self.iterations * self.num_envs

  @property
  def prefill_iterations(self) -> int:
    """Iterations before the first gradient step: updates start in the iteration whose
    collection brings the env steps to ``learning_starts``."""
    return max(0, -(-self.sac.learning_starts // self.num_envs) - 1)

  @property
  def num_chunks(self) -> int:
    """Chunks in the budget, the last one shorter where ``iterations_per_chunk`` does not divide it."""
    return -(-self.iterations // self.iterations_per_chunk)

  @property
  def buffer_slots(self) -> int:
    """Capacity of each environment's ring."""
    return self.sac.buffer_size // self.num_envs

  def validate(self, num_devices: int = 1) -> "TrainConfig":
    """Raises ValueError for settings that cannot work on ``num_devices``; returns self."""
    for name in ("num_envs", "iterations_per_chunk", "eval_envs"):
      if not getattr(self, name) >= 1:
        raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
    self.sac.validate()
    self.dual.validate()
    self.guard.validate()
    self.impl.validate({"num_envs": self.num_envs, "eval_envs": self.eval_envs}, num_devices)
    if self.buffer_slots < 1:
      raise ValueError(f"buffer_size={self.sac.buffer_size} is smaller than num_envs={self.num_envs}")
    if self.sac.n_step > self.buffer_slots:
      raise ValueError(f"n_step={self.sac.n_step} is longer than each env's replay ring "
                       f"(buffer_size / num_envs = {self.buffer_slots} transitions)")
    if self.eval_time_action not in EVAL_TIME_ACTIONS:
      raise ValueError(f"eval_time_action must be one of {EVAL_TIME_ACTIONS}, got {self.eval_time_action!r}")
    if not 0 <= self.deterministic_envs < self.num_envs:
      raise ValueError(f"deterministic_envs must be in [0, num_envs={self.num_envs}), got "
                       f"{self.deterministic_envs}")
    for name, value in (("num_envs", self.num_envs), ("batch_size", self.sac.batch_size),
                        ("eval_envs", self.eval_envs)):
      if value % num_devices:
        raise ValueError(f"{name}={value} does not divide over {num_devices} devices")
    return self
