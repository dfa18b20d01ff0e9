"""Pure loss functions of SAC on the (constrained) CTC-MDP (paper Sec. 4.2, Eqs. 11-14).

Penalty convention (scale-free): penalty(δ) = n·δ/Δ − 1, i.e. the decision time relative to
the target Δ. ``lam`` is 0 in ``ctc`` mode; ``mdp`` mode has no time action, discount exponent 1.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def time_penalty(decision_dt: jax.Array, target_decision_dt: float) -> jax.Array:
  """Scale-free constraint term n·δ/Δ − 1 (positive when the decision is longer than Δ)."""
  return decision_dt / target_decision_dt - 1.0


def decision_discount(gamma: float, decision_dt: jax.Array, decision_dt_ref: float,
                      learns_dt: bool) -> jax.Array:
  """γ^(n·δ/Δ_ref): discount of one decision of ``decision_dt`` s (exactly γ in ``mdp`` mode)."""
  if not learns_dt:
    return jnp.full_like(decision_dt, gamma)
  return gamma ** (decision_dt / decision_dt_ref)


def critic_target(reward, terminal, discount, next_q_min, next_log_prob, next_penalty, alpha, lam,
                  next_entropy_weight=1.0, window_penalty=None):
  """Eq. 11: R + γ^(n·δ/Δ_ref)·(1−terminal)·(min_i Q'_i(s',a') − w'·α·logπ(a'|s') + λ·penalty(δ')).

  ``terminal`` is the unhealthy/blow-up flag only; a truncated transition bootstraps.
  w' = 1 counts entropy per decision (the paper); w' = n·δ'/Δ_ref counts it per unit of time.
  An n-step return (ctc_jax/sac/returns.py) brings R, the discount and the discounted penalties of the
  decisions inside its window (``window_penalty``, also multiplied by λ).
  """
  soft_next = next_q_min - next_entropy_weight * alpha * next_log_prob + lam * next_penalty
  if window_penalty is not None:
    reward = reward + lam * window_penalty
  return jax.lax.stop_gradient(reward + discount * (1.0 - terminal) * soft_next)


def critic_loss(q: jax.Array, target: jax.Array) -> jax.Array:
  """Eq. 12: squared TD error, ``q`` of shape (num_critics, batch), summed over critics."""
  return 0.5 * jnp.sum(jnp.mean((q - target[None]) ** 2, axis=-1))


def hl_gauss(target: jax.Array, v_min: float, v_max: float, bins: int, sigma_ratio: float = 0.75) -> jax.Array:
  """HL-Gauss (Farebrother et al., 2024): the probabilities, over ``bins`` atoms evenly spaced on
  [v_min, v_max], of a Gaussian at each ``target`` (clipped into the support) whose σ is
  ``sigma_ratio`` bin widths, each atom's mass that of its bin; shape ``target.shape + (bins,)``."""
  width = (v_max - v_min) / (bins - 1)
  edges = v_min - 0.5 * width + width * jnp.arange(bins + 1, dtype=jnp.float32)
  t = jnp.clip(target, v_min, v_max)[..., None]
  cdf = jax.scipy.special.erf((edges - t) / (math.sqrt(2.0) * sigma_ratio * width))
  mass = cdf[..., 1:] - cdf[..., :-1]
  return mass / jnp.sum(mass, axis=-1, keepdims=True)


def categorical_critic_loss(logits: jax.Array, target_probs: jax.Array) -> jax.Array:
  """Cross-entropy of each critic's logits (num_critics, batch, bins) against the target's
  distribution (batch, bins), averaged over the batch, summed over critics (as ``critic_loss``)."""
  log_probs = jax.nn.log_softmax(logits, axis=-1)
  return -jnp.sum(jnp.mean(jnp.sum(target_probs[None] * log_probs, axis=-1), axis=-1))


def actor_loss(q_min, log_prob, penalty, alpha, lam, entropy_weight=1.0) -> jax.Array:
  """Eq. 13 (as a loss): −E[min_i Q_i(s,a) + λ·penalty(δ) − w·α·logπ(a|s)], pathwise through δ
  (and through w = n·δ/Δ_ref when the entropy is counted per unit of time)."""
  return jnp.mean(entropy_weight * alpha * log_prob - q_min - lam * penalty)


def temperature_loss(log_alpha, log_prob, target_entropy) -> jax.Array:
  """SAC's automatic entropy tuning: α·stop_gradient(−logπ − H_target)."""
  return jnp.exp(log_alpha) * jax.lax.stop_gradient(jnp.mean(-log_prob - target_entropy))
