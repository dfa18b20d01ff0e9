"""Per-environment time configuration (paper Table 3) and its validation.

Units: ``sim_dt`` is the physics timestep δ (seconds per frame); ``decision_dt`` is the time one
decision lasts, ``frame_skip * sim_dt``; ``episode_seconds`` is the physical duration H.
"""

from __future__ import annotations

import dataclasses
import math

MODES = ("mdp", "ctc", "constrained")


@dataclasses.dataclass(frozen=True)
class EnvConfig:
  """Time settings of one CTC environment. Every field can be overridden in ``envs.make``."""

  mode: str = "constrained"
  """``mdp`` (fixed δ = sim_dt_ori, no time action), ``ctc`` or ``constrained`` (δ is the last action)."""
  sim_dt_ori: float = 0.002
  """Nominal physics timestep δ_ori of the Gymnasium task (s)."""
  sim_dt_min: float = 0.00064
  """Smallest physics timestep the policy may pick (s)."""
  sim_dt_max: float = 0.0064
  """Largest physics timestep the policy may pick (s)."""
  frame_skip: int = 4
  """Physics frames per decision, n (static)."""
  episode_seconds: float = 8.0
  """Physical duration H after which an episode is truncated (s)."""
  target_decision_dt: float = 0.008
  """Target average decision time Δ for the constrained mode (s of decision time, n·δ)."""
  physics: str = "exact"
  """Physics profile name (see ``envs.physics``)."""

  @property
  def learns_dt(self) -> bool:
    return self.mode != "mdp"

  @property
  def decision_dt_ori(self) -> float:
    """Nominal decision time Δ_ref = n·δ_ori (s); the discount is γ^(decision_dt / Δ_ref)."""
    return self.frame_skip * self.sim_dt_ori

  @property
  def decision_dt_min(self) -> float:
    return self.frame_skip * self.sim_dt_min

  @property
  def decision_dt_max(self) -> float:
    return self.frame_skip * self.sim_dt_max

  @property
  def nominal_decisions(self) -> int:
    """Decisions per full-length episode at δ_ori (1000 for all three tasks)."""
    return int(round(self.episode_seconds / self.decision_dt_ori))

  @property
  def time_slack(self) -> float:
    """An episode is truncated once its physical time is within this of H.

    Half the shortest decision: robust to float32 round-off in the running time (1000 sums of
    0.008 s drift by ~1e-5 s) while never cutting an episode a whole decision short.
    """
    return 0.5 * self.decision_dt_min

  def validate(self) -> "EnvConfig":
    """Raises ValueError with a plain message for settings that cannot work; returns self."""
    if self.mode not in MODES:
      raise ValueError(f"unknown mode {self.mode!r}; expected one of {', '.join(MODES)}")
    if not (isinstance(self.frame_skip, int) and self.frame_skip >= 1):
      raise ValueError(f"frame_skip must be a positive integer, got {self.frame_skip!r}")
    for name in ("sim_dt_ori", "sim_dt_min", "sim_dt_max", "episode_seconds", "target_decision_dt"):
      value = getattr(self, name)
      if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
        raise ValueError(f"{name} must be a positive number of seconds, got {value!r}")
    if self.sim_dt_min > self.sim_dt_max:
      raise ValueError(
          f"timestep bounds are reversed: sim_dt_min={self.sim_dt_min} > sim_dt_max={self.sim_dt_max}")
    if self.learns_dt:
      lo, hi = self.decision_dt_min, self.decision_dt_max
      if not lo <= self.target_decision_dt <= hi:
        raise ValueError(
            f"target_decision_dt={self.target_decision_dt} s cannot be reached: decisions last "
            f"between frame_skip*sim_dt_min={lo:g} s and frame_skip*sim_dt_max={hi:g} s")
    return self

  def sim_dt_from_action(self, u):
    """Affine map of the time action u ∈ [-1, 1] to δ ∈ [sim_dt_min, sim_dt_max] (u is clipped).

    u = -1 gives δ_min, u = +1 gives δ_max; the map is linear in between.
    """
    import jax.numpy as jnp
    u = jnp.clip(u, -1.0, 1.0)
    return self.sim_dt_min + 0.5 * (u + 1.0) * (self.sim_dt_max - self.sim_dt_min)
