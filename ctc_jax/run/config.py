"""``RunConfig``: the host loop's settings (length in wall clock, evaluation cadence, calls,
checkpoints, where the run is written). None of them changes what a chunk computes."""

from __future__ import annotations

import dataclasses
import math

from ctc_jax.sac.parts import MaybeFloat, MaybeInt, MaybeStr


@dataclasses.dataclass(frozen=True)
class RunConfig:
  """The host loop: wall clock, evaluations, calls, checkpoints, the run directory."""

  max_minutes: MaybeFloat = None
  """Wall-clock budget of training."""
  eval_every_env_steps: MaybeInt = None
  """Eval cadence; None: ten a run; 0: none."""
  chunk_seconds: float = 5.0
  """Seconds per compiled call."""
  checkpoint_every: int = 5
  """Chunks between checkpoints."""
  keep_checkpoints: int = 3
  """Latest checkpoints kept."""
  log_dir: str = "runs"
  """Parent of run directories."""
  run_name: MaybeStr = None
  """Run dir; None: env, mode, seed, time."""
  progress: bool = True
  """Show a progress bar."""

  @property
  def max_seconds(self) -> float | None:
    return None if self.max_minutes is None else 60.0 * self.max_minutes

  def validate(self) -> "RunConfig":
    """Raises ValueError for a setting that cannot work; returns self."""
    if self.checkpoint_every < 0:
      raise ValueError(f"checkpoint_every must be >= 0, got {self.checkpoint_every}")
    if not (math.isfinite(self.chunk_seconds) and self.chunk_seconds >= 0):
      raise ValueError(f"chunk_seconds must be a finite number >= 0, got {self.chunk_seconds}")
    if self.eval_every_env_steps is not None and self.eval_every_env_steps < 0:
      raise ValueError(f"eval_every_env_steps must be >= 0 (0: never), got {self.eval_every_env_steps}")
    if self.keep_checkpoints < 1:
      raise ValueError(f"keep_checkpoints must be >= 1, got {self.keep_checkpoints}")
    if self.max_minutes is not None and not (math.isfinite(self.max_minutes) and self.max_minutes > 0):
      raise ValueError(f"max_minutes must be a finite number > 0, got {self.max_minutes}")
    return self

  def eval_every_iterations(self, num_envs: int, iterations: int) -> int:
    """Iterations between evaluations for a run of ``iterations`` of ``num_envs`` decisions
    (at multiples of it, whatever the chunk length); 0: none."""
    if self.eval_every_env_steps is None:  # ten evaluations after the untrained policy's
      return max(1, iterations // 10)
    return math.ceil(self.eval_every_env_steps / num_envs)
