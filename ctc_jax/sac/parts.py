"""The parts of ``TrainConfig``, one frozen dataclass per concern: ``SACConfig`` (networks,
optimisers, targets, replay), ``DualConfig`` (λ), ``GuardConfig`` (the training budget guard) and
``ImplConfig`` (speed knobs that compute the same function). No two share a field name."""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Literal, Optional

import tyro

# Optional options shown with a plain metavar (``--env-chunk INT``, not ``{None}|INT``) in --help
MaybeInt = Annotated[Optional[int], tyro.conf.arg(metavar="INT")]
MaybeFloat = Annotated[Optional[float], tyro.conf.arg(metavar="FLOAT")]
MaybeStr = Annotated[Optional[str], tyro.conf.arg(metavar="STR")]
MaybeBool = Annotated[Optional[bool], tyro.conf.arg(metavar="{True,False}")]
# A part's flags in --help: a group under the part's name, without the flag prefix or a description
# (the class docstring, kept for readers of the code)
FLAT_GROUP = tyro.conf.arg(help="")

DUAL_ESTIMATORS = ("collected", "recent", "policy", "episodes")
EVAL_TIME_ACTIONS = ("expected", "tanh_mean")
UPDATE_PASSES = ("auto", "batched", "separate")
TRAIN_BUDGET_GUARDS = ("off", "chunk_pooled")
TIME_DISTRIBUTIONS = ("tanh_gaussian", "beta")  # ctc_jax/sac/distributions.py


@dataclasses.dataclass(frozen=True)
class SACConfig:
  """SAC: networks, optimisers, targets, replay."""

  batch_size: int = 256
  """Transitions per gradient step."""
  updates_per_step: int = 16
  """Gradient steps G per iteration."""
  buffer_size: int = 1_000_000
  """Replay capacity in transitions."""
  learning_starts: int = 10_000
  """Random-action steps before updates."""
  actor_lr: float = 3e-4
  """Actor learning rate."""
  critic_lr: float = 3e-4
  """Critic learning rate."""
  alpha_lr: float = 3e-4
  """Learning rate of log α."""
  gamma: float = 0.99
  """Discount per nominal decision."""
  tau: float = 0.005
  """Polyak rate of the target critics."""
  target_entropy: MaybeFloat = None
  """α's target; None: −5, or −|A| in mdp."""
  init_alpha: float = 1.0
  """Initial α."""
  actor_hidden: tuple[int, ...] = (256, 256)
  """Actor hidden sizes."""
  critic_hidden: tuple[int, ...] = (256, 256)
  """Critic hidden sizes."""
  actor_layer_norm: bool = False
  """LayerNorm in the actor."""
  critic_layer_norm: bool = False
  """LayerNorm in the critics."""
  critic_bins: int = 0
  """0: scalar critics; N: HL-Gauss, N bins."""
  critic_v_min: float = -100.0
  """Lowest bin of the critics."""
  critic_v_max: float = 1000.0
  """Highest bin of the critics."""
  time_distribution: Literal[TIME_DISTRIBUTIONS] = "tanh_gaussian"
  """Time action distribution."""
  n_step: int = 1
  """Decisions per critic target."""
  policy_delay: int = 1
  """Critic steps per actor step."""
  weight_decay: float = 0.0
  """AdamW weight decay; 0: Adam."""
  entropy_per_time: tyro.conf.Suppress[bool] = False
  """Scale the entropy bonus −α·logπ by n·δ/Δ_ref like the reward, instead of once per decision."""
  normalize_observations: bool = True
  """Running mean/var normalisation."""
  reward_scale: float = 1.0
  """Reward multiplier in the target."""

  def resolved_target_entropy(self, action_size: int, learns_dt: bool) -> float:
    if self.target_entropy is not None:
      return float(self.target_entropy)
    return -5.0 if learns_dt else -float(action_size)

  def validate(self) -> "SACConfig":
    for name in ("batch_size", "updates_per_step", "buffer_size", "n_step", "policy_delay"):
      if not getattr(self, name) >= 1:
        raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
    if self.critic_bins and not (self.critic_bins >= 2 and math.isfinite(self.critic_v_min)
                                 and math.isfinite(self.critic_v_max) and self.critic_v_min < self.critic_v_max):
      raise ValueError(f"a distributional critic needs critic_bins >= 2 and finite critic_v_min < critic_v_max, "
                       f"got {self.critic_bins} bins on [{self.critic_v_min}, {self.critic_v_max}]")
    for name in ("actor_hidden", "critic_hidden"):
      sizes = getattr(self, name)
      if not sizes or any(not isinstance(n, int) or n < 1 for n in sizes):
        raise ValueError(f"{name} must be one or more layer sizes >= 1, got {sizes}")
    for name in ("init_alpha", "reward_scale"):
      if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {getattr(self, name)}")
    if self.target_entropy is not None and not math.isfinite(self.target_entropy):
      raise ValueError(f"target_entropy must be a finite number (or None: the default), "
                       f"got {self.target_entropy}")
    for name in ("actor_lr", "critic_lr", "alpha_lr", "weight_decay"):  # a learning rate of 0 freezes that part
      if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {getattr(self, name)}")
    if self.time_distribution not in TIME_DISTRIBUTIONS:
      raise ValueError(f"time_distribution must be one of {TIME_DISTRIBUTIONS}, got {self.time_distribution!r}")
    if not (0 < self.gamma <= 1 and 0 < self.tau <= 1 and math.isfinite(self.gamma)):
      raise ValueError(f"need 0 < gamma <= 1 and 0 < tau <= 1, got {self.gamma}, {self.tau}")
    return self


@dataclasses.dataclass(frozen=True)
class DualConfig:
  """λ, the budget's multiplier: its PID update and what it measures."""

  constrained: MaybeBool = None
  """λ on or off; None: as the mode says."""
  init_lambda: float = 1.0
  """Initial λ."""
  dual_lr: float = 3e-3
  """Integral gain of λ's PID."""
  dual_kp: float = 10.0
  """Proportional gain of λ's PID."""
  dual_kd: tyro.conf.Suppress[float] = 0.0
  """Derivative gain K_d of λ on the rise of the violation between gradient steps (0: none)."""
  dual_kp_slack: tyro.conf.Suppress[Optional[float]] = None
  """Proportional gain of λ while the mean is above the target (slack); None: ``dual_kp``
  (symmetric). 0: the P term acts on violations only."""
  dual_estimator: tyro.conf.Suppress[str] = "collected"
  """Mean decision time the dual sees: ``collected`` = the decisions just taken, pooled over the
  last ``dual_window`` iterations (on-policy, decision-weighted); ``recent`` = the current
  policy's δ on states of the last ``dual_window`` iterations, the shorter of the sampled mean and
  the deployed rule's; ``policy`` = δ sampled from π on the replay batch (the paper's Eq. 14);
  ``episodes`` = EMA of finished episodes' mean decision time (Eq. 7's per-episode ratio)."""
  dual_window: int = 20
  """Iterations of decisions λ pools."""
  dual_margin: float = 0.08
  """λ holds the mean at (1 + margin)·Δ."""
  episode_ema_rate: tyro.conf.Suppress[float] = 0.05
  """Weight of each iteration's finished episodes in the EMA of episode mean decision time (a log)."""
  target_decision_dt_range: Annotated[Optional[tuple[float, float]], tyro.conf.arg(metavar="LO HI")] = None
  """Contextual Δ: each episode draws Δ from [LO, HI] s; the networks see it."""
  dual_bins: int = 8
  """Contextual Δ: λ's bins over log Δ."""

  def lambda_on(self, env_config) -> bool:
    """Whether λ is on for ``env_config`` (see ``constrained``); ValueError if it cannot be."""
    if self.constrained is None:
      return env_config.mode == "constrained"
    if self.constrained and not env_config.learns_dt:
      raise ValueError("constrained=True needs a time action: the env's mode is mdp")
    return bool(self.constrained)

  def validate(self) -> "DualConfig":
    if self.dual_estimator not in DUAL_ESTIMATORS:
      raise ValueError(f"dual_estimator must be one of {DUAL_ESTIMATORS}, got {self.dual_estimator!r}")
    if self.dual_window < 1:
      raise ValueError(f"dual_window must be >= 1, got {self.dual_window}")
    if not (math.isfinite(self.init_lambda) and self.init_lambda >= 0):
      raise ValueError(f"init_lambda must be a finite number >= 0, got {self.init_lambda}")
    if self.target_decision_dt_range is not None:
      lo, hi = self.target_decision_dt_range
      if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
        raise ValueError(f"target_decision_dt_range needs 0 < LO <= HI, got {lo} {hi}")
      if self.dual_estimator != "collected":
        raise ValueError("target_decision_dt_range measures each Δ's decisions as they are collected: "
                         f"it needs dual_estimator=collected, got {self.dual_estimator!r}")
    if self.dual_bins < 1:
      raise ValueError(f"dual_bins must be >= 1, got {self.dual_bins}")
    if not 0 < self.episode_ema_rate <= 1:
      raise ValueError(f"episode_ema_rate must be in (0, 1], got {self.episode_ema_rate}")
    for name in ("dual_lr", "dual_kp", "dual_kd", "dual_margin", "dual_kp_slack"):
      if getattr(self, name) is None:
        continue
      if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {getattr(self, name)}")
    return self


@dataclasses.dataclass(frozen=True)
class GuardConfig:
  """The constrained mode's guard on the decisions collected in training."""

  train_budget_guard: tyro.conf.Suppress[str] = "chunk_pooled"
  """Constrained mode: a guard that lengthens decisions collected in training (warm-up and sampled)
  so their mean decision time stays ≥ Δ over a scope. The replay holds the decisions taken; the
  dual sees the policy's own δ (before the guard), so λ still teaches the policy the budget.
  ``chunk_pooled``: one credit per chunk, pooled over the sampling envs, so every chunk's
  collected mean is ≥ Δ; a step is guarded only when it would take that mean below Δ, and then
  its shortest decisions are raised to one common floor, the lowest that keeps it
  (ctc_jax/deployed.pooled_guard). ``off``: the policy's decisions alone (the paper's method)."""

  def validate(self) -> "GuardConfig":
    if self.train_budget_guard not in TRAIN_BUDGET_GUARDS:
      raise ValueError(f"train_budget_guard must be one of {TRAIN_BUDGET_GUARDS}, "
                       f"got {self.train_budget_guard!r}")
    return self


@dataclasses.dataclass(frozen=True)
class ImplConfig:
  """Speed knobs: the same function, computed another way."""

  update_passes: tyro.conf.Suppress[str] = "auto"
  """How a gradient step runs its networks, the same update either way: ``batched`` (one gradient
  of one joint loss, fewest kernels), ``separate`` (one pass per loss) or ``auto`` (batched on a
  GPU or TPU, separate on a CPU). A speed knob: the Python API and benchmarks set it."""
  learner_unroll: tyro.conf.Suppress[int] = 1
  """Gradient steps per trip of the compiled loop over the G steps (``lax.scan``'s ``unroll``): the
  same steps, fewer loop trips for a longer compile. A speed knob, like ``update_passes``."""
  env_chunk: MaybeInt = None
  """Envs per vmapped physics step; 0: all."""

  def resolved_update_passes(self, platform: str) -> str:
    """``update_passes`` on ``platform`` (``jax.default_backend()``): ``batched`` or ``separate``."""
    if self.update_passes != "auto":
      return self.update_passes
    return "separate" if platform == "cpu" else "batched"

  def resolved_env_chunk(self, batch: int, platform: str, num_devices: int = 1, backend: str = "jax",
                         cpu_chunk: int = 16) -> int:
    """Envs per vmapped step for a batch of ``batch`` (see ``env_chunk``; ``cpu_chunk``: the env's
    ``cpu_env_chunk`` c, so that batches above 2c step in the largest chunk of c/2 to c envs that
    divides them): the whole batch is 0. Only MJX's ``jax`` backend is stepped in chunks (Warp's
    bridge runs the batch as its worlds)."""
    if self.env_chunk is not None:
      if self.env_chunk and backend != "jax":
        raise ValueError(f"env_chunk={self.env_chunk} needs backend 'jax', got {backend!r}; pass env_chunk=0")
      return 0 if self.env_chunk >= batch else self.env_chunk
    chunk = cpu_chunk
    if platform != "cpu" or num_devices > 1 or backend != "jax" or batch <= 2 * chunk:
      return 0
    return next((d for d in range(chunk, chunk // 2 - 1, -1) if batch % d == 0), 0)

  def validate(self, batches: dict[str, int], num_devices: int = 1) -> "ImplConfig":
    """``batches``: the env batches (name: size) that ``env_chunk`` must divide."""
    if self.learner_unroll < 1:
      raise ValueError(f"learner_unroll must be >= 1, got {self.learner_unroll}")
    if self.update_passes not in UPDATE_PASSES:
      raise ValueError(f"update_passes must be one of {UPDATE_PASSES}, got {self.update_passes!r}")
    if self.env_chunk is not None:
      if self.env_chunk < 0:
        raise ValueError(f"env_chunk must be >= 0 (0: the whole batch at once), got {self.env_chunk}")
      for name, batch in batches.items():
        if 0 < self.env_chunk < batch and batch % self.env_chunk:
          raise ValueError(f"env_chunk={self.env_chunk} does not divide {name}={batch}")
      if self.env_chunk and num_devices > 1:
        raise ValueError(f"env_chunk={self.env_chunk} needs one device (the batch is split over "
                         f"{num_devices}); pass env_chunk=0 or leave it to auto")
    return self


PARTS = {"sac": SACConfig, "dual": DualConfig, "guard": GuardConfig, "impl": ImplConfig}


def json_fields(cls, values: dict) -> dict:
  """Keyword arguments of dataclass ``cls`` from its saved JSON form: lists back to tuples, keys
  that are not its fields dropped."""
  names = {f.name for f in dataclasses.fields(cls)}
  return {k: tuple(v) if isinstance(v, list) else v for k, v in values.items() if k in names}
