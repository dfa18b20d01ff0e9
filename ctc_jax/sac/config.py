"""Hyper-parameters of the learner: one frozen dataclass, derived values as properties."""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Optional

import tyro

# Optional options shown with a plain metavar (``--env-chunk INT``, not ``{None}|INT``) in --help
MaybeInt = Annotated[Optional[int], tyro.conf.arg(metavar="INT")]
MaybeFloat = Annotated[Optional[float], tyro.conf.arg(metavar="FLOAT")]
MaybeStr = Annotated[Optional[str], tyro.conf.arg(metavar="STR")]
MaybeBool = Annotated[Optional[bool], tyro.conf.arg(metavar="{True,False}")]

DUAL_ESTIMATORS = ("collected", "recent", "policy", "episodes")
EVAL_TIME_ACTIONS = ("expected", "tanh_mean")
UPDATE_PASSES = ("auto", "batched", "separate")
TRAIN_BUDGET_GUARDS = ("off", "chunk_pooled")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  """SAC on a (constrained) CTC-MDP; the env supplies δ, Δ and the mode."""

  num_envs: int = 64
  """Envs stepped in parallel."""
  env_chunk: MaybeInt = None
  """Envs per vmapped physics step; 0: all."""
  total_env_steps: int = 1_000_000
  """Budget of env steps (decisions)."""
  iterations_per_chunk: int = 1000
  """Iterations per train record and checkpoint unit."""
  batch_size: int = 256
  """Transitions per gradient step."""
  updates_per_step: int = 16
  """Gradient steps G per iteration."""
  update_passes: tyro.conf.Suppress[str] = "auto"
  """How a gradient step runs its networks, the same update either way: ``batched`` (one gradient
  of one joint loss, fewest kernels), ``separate`` (one pass per loss) or ``auto`` (batched on a
  GPU or TPU, separate on a CPU). A speed knob: the Python API and benchmarks set it."""
  learner_unroll: tyro.conf.Suppress[int] = 1
  """Gradient steps per trip of the compiled loop over the G steps (``lax.scan``'s ``unroll``): the
  same steps, fewer loop trips for a longer compile. A speed knob, like ``update_passes``."""
  buffer_size: int = 1_000_000
  """Replay capacity in transitions."""
  learning_starts: int = 10_000
  """Random-action env steps before updates."""
  actor_lr: float = 3e-4
  """Actor learning rate."""
  critic_lr: float = 3e-4
  """Critic learning rate."""
  alpha_lr: float = 3e-4
  """Learning rate of log α."""
  dual_lr: float = 3e-3
  """Integral gain of λ's PID."""
  dual_kp: float = 10.0
  """Proportional gain of λ's PID."""
  dual_kd: tyro.conf.Suppress[float] = 0.0
  """Derivative gain K_d of λ on the rise of the violation between gradient steps (0: none)."""
  dual_kp_slack: tyro.conf.Suppress[Optional[float]] = None
  """Proportional gain of λ while the mean is above the target (slack); None: ``dual_kp``
  (symmetric). 0: the P term acts on violations only."""
  gamma: float = 0.99
  """Discount per nominal decision."""
  tau: float = 0.005
  """Polyak rate of the target critics."""
  target_entropy: MaybeFloat = None
  """α's target entropy; None: −5, or −|A| in mdp."""
  init_alpha: float = 1.0
  """Initial α."""
  init_lambda: float = 1.0
  """Initial λ."""
  constrained: MaybeBool = None
  """λ on or off; None: as the mode says."""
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
  actor_hidden: tuple[int, ...] = (256, 256)
  """Actor hidden sizes."""
  critic_hidden: tuple[int, ...] = (256, 256)
  """Critic hidden sizes."""
  actor_layer_norm: bool = False
  """LayerNorm in the actor."""
  critic_layer_norm: bool = False
  """LayerNorm in the critics."""
  critic_bins: int = 0
  """0: scalar critics; N: HL-Gauss over N bins."""
  critic_v_min: float = -100.0
  """Lowest bin of the critics."""
  critic_v_max: float = 1000.0
  """Highest bin of the critics."""
  n_step: int = 1
  """Decisions per critic target."""
  policy_delay: int = 1
  """Critic steps per actor step."""
  weight_decay: float = 0.0
  """AdamW weight decay; 0: Adam."""
  entropy_per_time: tyro.conf.Suppress[bool] = False
  """Scale the entropy bonus −α·logπ by n·δ/Δ_ref like the reward, instead of once per decision."""
  deterministic_envs: tyro.conf.Suppress[int] = 0
  """The last this many envs act with the deployed policy: an online evaluation, and the dual then
  holds the budget for both groups (it sees the shorter pooled decision time)."""
  eval_time_action: tyro.conf.Suppress[str] = "tanh_mean"
  """The deployed time action: ``tanh_mean`` (tanh of the mean, like the torques) or ``expected``
  (the stochastic policy's expected δ)."""
  train_budget_guard: tyro.conf.Suppress[str] = "chunk_pooled"
  """Constrained mode: a guard that lengthens decisions collected in training (warm-up and sampled)
  so their mean decision time stays ≥ Δ over a scope. The replay holds the decisions taken; the
  dual sees the policy's own δ (before the guard), so λ still teaches the policy the budget.
  ``chunk_pooled``: one credit per chunk, pooled over the sampling envs, so every chunk's
  collected mean is ≥ Δ; a step is guarded only when it would take that mean below Δ, and then
  its shortest decisions are raised to one common floor, the lowest that keeps it
  (ctc_jax/deployed.pooled_guard). ``off``: the policy's decisions alone (the paper's method)."""
  normalize_observations: bool = True
  """Normalise observations (running mean/var)."""
  reward_scale: float = 1.0
  """Reward multiplier in the target."""
  eval_envs: int = 16
  """Episodes per evaluation."""
  seed: int = 0
  """Seed of the run."""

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
    return max(0, -(-self.learning_starts // self.num_envs) - 1)

  @property
  def num_chunks(self) -> int:
    """Chunks in the budget, the last one shorter where ``iterations_per_chunk`` does not divide it."""
    return -(-self.iterations // self.iterations_per_chunk)

  @property
  def buffer_slots(self) -> int:
    """Capacity of each environment's ring."""
    return self.buffer_size // self.num_envs

  def lambda_on(self, env_config) -> bool:
    """Whether λ is on for ``env_config`` (see ``constrained``); ValueError if it cannot be."""
    if self.constrained is None:
      return env_config.mode == "constrained"
    if self.constrained and not env_config.learns_dt:
      raise ValueError("constrained=True needs a time action: the env's mode is mdp")
    return bool(self.constrained)

  def resolved_target_entropy(self, action_size: int, learns_dt: bool) -> float:
    if self.target_entropy is not None:
      return float(self.target_entropy)
    return -5.0 if learns_dt else -float(action_size)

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

  def validate(self, num_devices: int = 1) -> "TrainConfig":
    """Raises ValueError for settings that cannot work on ``num_devices``; returns self."""
    for name in ("num_envs", "batch_size", "updates_per_step", "buffer_size", "iterations_per_chunk",
                 "eval_envs", "learner_unroll", "n_step", "policy_delay"):
      if not getattr(self, name) >= 1:
        raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
    if self.buffer_slots < 1:
      raise ValueError(f"buffer_size={self.buffer_size} is smaller than num_envs={self.num_envs}")
    if self.critic_bins and not (self.critic_bins >= 2 and math.isfinite(self.critic_v_min)
                                 and math.isfinite(self.critic_v_max) and self.critic_v_min < self.critic_v_max):
      raise ValueError(f"a distributional critic needs critic_bins >= 2 and finite critic_v_min < critic_v_max, "
                       f"got {self.critic_bins} bins on [{self.critic_v_min}, {self.critic_v_max}]")
    if self.n_step > self.buffer_slots:
      raise ValueError(f"n_step={self.n_step} is longer than each env's replay ring "
                       f"(buffer_size / num_envs = {self.buffer_slots} transitions)")
    for name in ("actor_hidden", "critic_hidden"):
      sizes = getattr(self, name)
      if not sizes or any(not isinstance(n, int) or n < 1 for n in sizes):
        raise ValueError(f"{name} must be one or more layer sizes >= 1, got {sizes}")
    for name, choices in (("dual_estimator", DUAL_ESTIMATORS), ("eval_time_action", EVAL_TIME_ACTIONS),
                          ("train_budget_guard", TRAIN_BUDGET_GUARDS), ("update_passes", UPDATE_PASSES)):
      if getattr(self, name) not in choices:
        raise ValueError(f"{name} must be one of {choices}, got {getattr(self, name)!r}")
    if self.env_chunk is not None:
      if self.env_chunk < 0:
        raise ValueError(f"env_chunk must be >= 0 (0: the whole batch at once), got {self.env_chunk}")
      for name in ("num_envs", "eval_envs"):
        batch = getattr(self, name)
        if 0 < self.env_chunk < batch and batch % self.env_chunk:
          raise ValueError(f"env_chunk={self.env_chunk} does not divide {name}={batch}")
      if self.env_chunk and num_devices > 1:
        raise ValueError(f"env_chunk={self.env_chunk} needs one device (the batch is split over "
                         f"{num_devices}); pass env_chunk=0 or leave it to auto")
    if not 0 <= self.deterministic_envs < self.num_envs:
      raise ValueError(f"deterministic_envs must be in [0, num_envs={self.num_envs}), got "
                       f"{self.deterministic_envs}")
    if self.dual_window < 1:
      raise ValueError(f"dual_window must be >= 1, got {self.dual_window}")
    for name in ("init_alpha", "reward_scale"):
      if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
        raise ValueError(f"{name} must be a finite number > 0, got {getattr(self, name)}")
    if not (math.isfinite(self.init_lambda) and self.init_lambda >= 0):
      raise ValueError(f"init_lambda must be a finite number >= 0, got {self.init_lambda}")
    if self.target_entropy is not None and not math.isfinite(self.target_entropy):
      raise ValueError(f"target_entropy must be a finite number (or None: the default), "
                       f"got {self.target_entropy}")
    if not 0 < self.episode_ema_rate <= 1:
      raise ValueError(f"episode_ema_rate must be in (0, 1], got {self.episode_ema_rate}")
    for name in ("actor_lr", "critic_lr", "alpha_lr",  # a learning rate of 0 freezes that part
                 "weight_decay", "dual_lr", "dual_kp", "dual_kd", "dual_margin", "dual_kp_slack"):
      if getattr(self, name) is None:
        continue
      if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {getattr(self, name)}")
    if not (0 < self.gamma <= 1 and 0 < self.tau <= 1 and math.isfinite(self.gamma)):
      raise ValueError(f"need 0 < gamma <= 1 and 0 < tau <= 1, got {self.gamma}, {self.tau}")
    for name in ("num_envs", "batch_size", "eval_envs"):
      if getattr(self, name) % num_devices:
        raise ValueError(f"{name}={getattr(self, name)} does not divide over {num_devices} devices")
    return self


def json_fields(cls, values: dict) -> dict:
  """Keyword arguments of dataclass ``cls`` from its saved JSON form: lists back to tuples, keys
  that are not its fields dropped."""
  names = {f.name for f in dataclasses.fields(cls)}
  return {k: tuple(v) if isinstance(v, list) else v for k, v in values.items() if k in names}
