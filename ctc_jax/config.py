"""Hyper-parameters of the learner: one frozen dataclass, derived values as properties."""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

DUAL_ESTIMATORS = ("policy", "episodes", "collected")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """SAC on a (constrained) CTC-MDP; the mode itself comes from the environment's config."""

  num_envs: int = 64
  """Environments stepped in parallel; one iteration takes one decision from each."""
  total_env_steps: int = 1_000_000
  """Budget of decisions (summed over environments) for ``train``."""
  iterations_per_chunk: int = 1000
  """Iterations run by one ``train_chunk`` call (the host logs/checkpoints between chunks)."""
  batch_size: int = 256
  """Transitions per gradient step."""
  updates_per_step: int = 16
  """Gradient steps G per iteration (update-to-data ratio is G / num_envs)."""
  buffer_size: int = 1_000_000
  """Replay capacity in transitions (split evenly into one ring per environment)."""
  learning_starts: int = 10_000
  """Env steps of uniform random actions before the first gradient step."""
  actor_lr: float = 3e-4
  """Adam learning rate of the actor."""
  critic_lr: float = 3e-4
  """Adam learning rate of the twin critics."""
  alpha_lr: float = 3e-4
  """Adam learning rate of log α (entropy temperature)."""
  dual_lr: float = 3e-3
  """Adam learning rate of log λ (Lagrange multiplier of the decision-time constraint, Eq. 14)."""
  gamma: float = 0.99
  """Discount per nominal decision Δ_ref = n·δ_ori; a decision of n·δ s is discounted γ^(n·δ/Δ_ref)."""
  tau: float = 0.005
  """Polyak rate of the target critics."""
  target_entropy: Optional[float] = None
  """Target policy entropy of α's tuning; None = -5 in ctc/constrained (paper App. B), -action_size in mdp."""
  init_alpha: float = 1.0
  """Initial entropy temperature α."""
  init_lambda: float = 1.0
  """Initial Lagrange multiplier λ (constrained mode only)."""
  dual_estimator: str = "policy"
  """Mean penalty the dual sees: ``policy`` = δ' sampled from π on replay states (Eq. 14);
  ``episodes`` = EMA of finished episodes' mean decision time from the env bookkeeping;
  ``collected`` = mean decision time of the decisions the current iteration took (on-policy)."""
  episode_ema_rate: float = 0.05
  """Weight of each iteration's finished episodes in the EMA of episode mean decision time."""
  actor_hidden: tuple[int, ...] = (256, 256)
  """Hidden layer sizes of the actor MLP."""
  critic_hidden: tuple[int, ...] = (256, 256)
  """Hidden layer sizes of each critic MLP."""
  normalize_observations: bool = True
  """Normalise observations with running mean/var (kept in the train state)."""
  reward_scale: float = 1.0
  """Multiplies rewards in the critic target."""
  eval_envs: int = 16
  """Environments (one episode each) in ``evaluate``."""
  seed: int = 0
  """Seed a host script uses to make the key passed to ``init``/``train``."""

  @property
  def iterations(self) -> int:
    """Iterations in the whole budget (rounded down to whole chunks)."""
    return self.num_chunks * self.iterations_per_chunk

  @property
  def num_chunks(self) -> int:
    return self.total_env_steps // (self.num_envs * self.iterations_per_chunk)

  @property
  def buffer_slots(self) -> int:
    """Capacity of each environment's ring."""
    return self.buffer_size // self.num_envs

  def resolved_target_entropy(self, action_size: int, learns_dt: bool) -> float:
    if self.target_entropy is not None:
      return float(self.target_entropy)
    return -5.0 if learns_dt else -float(action_size)

  def validate(self, num_devices: int = 1) -> "TrainConfig":
    """Raises ValueError for settings that cannot work on ``num_devices``; returns self."""
    for name in ("num_envs", "batch_size", "updates_per_step", "buffer_size", "iterations_per_chunk",
                 "eval_envs"):
      if not getattr(self, name) >= 1:
        raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
    if self.buffer_slots < 1:
      raise ValueError(f"buffer_size={self.buffer_size} is smaller than num_envs={self.num_envs}")
    if self.dual_estimator not in DUAL_ESTIMATORS:
      raise ValueError(f"dual_estimator must be one of {DUAL_ESTIMATORS}, got {self.dual_estimator!r}")
    if not (self.init_alpha > 0 and self.init_lambda > 0):
      raise ValueError("init_alpha and init_lambda must be > 0 (they are stored as logs)")
    if not (0 < self.gamma <= 1 and 0 < self.tau <= 1 and math.isfinite(self.gamma)):
      raise ValueError(f"need 0 < gamma <= 1 and 0 < tau <= 1, got {self.gamma}, {self.tau}")
    for name in ("num_envs", "batch_size", "eval_envs"):
      if getattr(self, name) % num_devices:
        raise ValueError(f"{name}={getattr(self, name)} does not divide over {num_devices} devices")
    return self
