"""The Lagrange multiplier λ ≥ 0 of the decision-time constraint (paper Eq. 14) and its update.

λ = max(0, K_p·e + I + K_d·max(0, e − e_prev)) with I ← max(0, I + K_i·e), where
e = 1 + m − n·δ̄/Δ is the relative violation of the target (1 + m)·Δ, m = ``dual_margin`` (Stooke
et al. 2020); ``dual_kp_slack`` sets a separate K_p for e < 0 (0: the P term on violations only).
With K_p = K_d = 0 it is projected gradient descent on Eq. 14's λ·(n·δ̄/Δ − 1): each step moves
λ by K_i·|e|, whatever λ is, so λ re-engages from 0 within |Δλ|/(K_i·|e|) steps
(unlike Adam on log λ, whose step is proportional to λ and freezes once λ has decayed).
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from ctc_jax.sac.parts import DualConfig


@flax.struct.dataclass
class DualState:
  lam: jax.Array  # λ ≥ 0 as the losses use it
  integral: jax.Array  # I of the PID form (λ itself when K_p = K_d = 0)
  prev_error: jax.Array  # e of the previous step (derivative term)


def init(config: DualConfig) -> DualState:
  """λ = ``init_lambda``: one multiplier, or under contextual Δ one per bin (ctc_jax/context.py)."""
  shape = () if config.target_decision_dt_range is None else (config.dual_bins,)
  lam = jnp.full(shape, config.init_lambda, jnp.float32)
  return DualState(lam=lam, integral=lam, prev_error=jnp.zeros(shape, jnp.float32))


def update(config: DualConfig, dual: DualState, mean_penalty: jax.Array, measured=None) -> DualState:
  """One step of λ on the measured mean penalty n·δ̄/Δ − 1 (below ``dual_margin`` = violated).
  Per bin under contextual Δ; ``measured`` marks the bins that have decisions to measure (the
  others keep their state)."""
  mean_penalty = jax.lax.stop_gradient(mean_penalty).astype(jnp.float32)
  error = config.dual_margin - mean_penalty  # > 0: below (1 + margin)·Δ
  integral = jnp.maximum(0.0, dual.integral + config.dual_lr * error)
  kp_slack = config.dual_kp if config.dual_kp_slack is None else config.dual_kp_slack
  proportional = jnp.where(error > 0, config.dual_kp, kp_slack) * error
  lam = jnp.maximum(0.0, proportional + integral
                    + config.dual_kd * jnp.maximum(0.0, error - dual.prev_error))
  new = dual.replace(lam=lam, integral=integral, prev_error=error)
  if measured is None:
    return new
  return jax.tree.map(lambda a, b: jnp.where(measured, a, b), new, dual)


def loss(lam: jax.Array, mean_penalty: jax.Array) -> jax.Array:
  """Eq. 14 with the scale-free penalty, as logged: λ·stop_gradient(E[n·δ/Δ − 1]) (the mean over
  bins under contextual Δ)."""
  return jnp.mean(lam * jax.lax.stop_gradient(mean_penalty))
