"""The train state: one pytree that ``train_chunk`` reads and writes (checkpoint it whole)."""

from __future__ import annotations

from typing import Any

import flax.struct
import jax

from ctc_jax import replay
from ctc_jax.sac import dual as dual_lib
from ctc_jax import normalizer as obs_norm


@flax.struct.dataclass
class Learner:
  """Parameters and optimiser states of every trained quantity."""
  actor_params: Any
  critic_params: Any
  target_critic_params: Any
  actor_opt_state: Any
  critic_opt_state: Any
  alpha_opt_state: Any
  log_alpha: jax.Array
  dual: dual_lib.DualState  # unused (λ ≡ 0) outside the constrained mode


@flax.struct.dataclass
class TrainState:
  """Everything ``train_chunk`` reads and writes."""
  learner: Learner
  normalizer: obs_norm.NormalizerState
  buffer: replay.BufferState
  env_state: Any  # batched EnvState, leaves (num_envs, ...)
  key: jax.Array
  iteration: jax.Array  # int32
  env_steps: jax.Array  # int32: decisions taken, summed over environments
  grad_steps: jax.Array  # int32
  sim_seconds: jax.Array  # float32: physical time simulated, summed over environments
  episode_decision_dt: jax.Array  # float32: EMA of finished episodes' mean decision time (s)
  dt_window: jax.Array  # (dual_window, 2) float32: recent iterations' mean decision time (s) of
  # the sampling envs and of the deterministic ones
  dt_window_count: jax.Array  # int32: iterations written into dt_window so far
  chunk_credit: jax.Array  # (num_envs,) float32: Σ (n·δ − Δ) of each env's decisions in this chunk
  target_dt: jax.Array  # (num_envs,) float32: Δ (s) of each env's episode (drawn per episode
  # under contextual Δ, else the env's)
  bin_window: jax.Array  # contextual Δ: (dual_window, bins, 2) Σ n·δ/Δ and count of the sampling
  # envs' decisions per λ bin in recent iterations; else (0,)
  chunk_sums: Any  # {metric: scalar}: this chunk's per-iteration metrics summed so far
