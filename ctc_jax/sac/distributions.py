"""The policy's action distribution over the actor's (mean, log_std) per action entry: a
tanh-squashed Gaussian on every entry, or (``time_distribution = beta``) a Beta on the time action
with the torques still tanh-Gaussian.

The Beta time action t = 2u − 1, u ~ Beta(a, b), reads the actor's two outputs of its entry as its
mode m = sigmoid(mean) and its concentration κ = 2 + exp(−2·log_std):
a = 1 + m·(κ − 2), b = 1 + (1 − m)·(κ − 2). Then a, b ≥ 1 (one mode, at m, and a bounded density
on [0, 1]), and a smaller log_std concentrates it, as it narrows the Gaussian (Var u ≈
m(1 − m)/(κ + 1)). Its sample is reparameterised (implicit gradients of jax.random.beta's gamma
draws); its log-density is Beta's, less log 2 for t = 2u − 1. The deployed time action is the
mode, 2m − 1; the ``expected`` rule takes δ at the mean time action, 2·a/(a + b) − 1.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Optional

import jax
import jax.numpy as jnp

from ctc_jax.sac.parts import TIME_DISTRIBUTIONS

_U_EPS = 1e-6  # u is kept inside (0, 1) so that its log-density stays finite


def tanh_gaussian_entries(eps: jax.Array, mean: jax.Array, log_std: jax.Array):
  """tanh(mean + std·eps) and the log-density of each entry (with the tanh Jacobian)."""
  pre_tanh = mean + jnp.exp(log_std) * eps
  gaussian_log_prob = -0.5 * eps**2 - log_std - 0.5 * math.log(2 * math.pi)
  # log(1 - tanh(x)^2) = 2·(log 2 - x - softplus(-2x)), stable for large |x|.
  log_det = 2.0 * (math.log(2.0) - pre_tanh - jax.nn.softplus(-2.0 * pre_tanh))
  return jnp.tanh(pre_tanh), gaussian_log_prob - log_det


def tanh_gaussian(eps: jax.Array, mean: jax.Array, log_std: jax.Array):
  """A sample of tanh(N(mean, std)) from standard-normal draws ``eps``, and its log-density."""
  action, log_prob = tanh_gaussian_entries(eps, mean, log_std)
  return action, jnp.sum(log_prob, axis=-1)


def sample_tanh_gaussian(key: jax.Array, mean: jax.Array, log_std: jax.Array):
  """Reparameterised sample of tanh(N(mean, std)) and its log-density."""
  return tanh_gaussian(jax.random.normal(key, mean.shape, mean.dtype), mean, log_std)


def beta_params(mean: jax.Array, log_std: jax.Array) -> tuple[jax.Array, jax.Array]:
  """(a, b) of the Beta time action from its entry's actor outputs (module docstring)."""
  mode, spread = jax.nn.sigmoid(mean), jnp.exp(-2.0 * log_std)
  return 1.0 + mode * spread, 1.0 + (1.0 - mode) * spread


def beta_log_prob(t: jax.Array, a: jax.Array, b: jax.Array) -> jax.Array:
  """log-density of the time action t = 2u − 1 with u ~ Beta(a, b)."""
  u = jnp.clip(0.5 * (t + 1.0), _U_EPS, 1.0 - _U_EPS)
  log_beta = jax.scipy.special.gammaln(a) + jax.scipy.special.gammaln(b) - jax.scipy.special.gammaln(a + b)
  return (a - 1.0) * jnp.log(u) + (b - 1.0) * jnp.log1p(-u) - log_beta - math.log(2.0)


@dataclasses.dataclass(frozen=True)
class ActionDistribution:
  """The distribution of full actions: ``time`` is the env's time interface when its time action is
  Beta (its ``time_action`` / ``with_time_action`` say which entry), None for tanh-Gaussians only."""
  time: Optional[Any] = None

  @classmethod
  def of(cls, kind: str, time) -> "ActionDistribution":
    """For ``time_distribution`` ``kind`` and an env's time interface (mdp: no time action)."""
    if kind not in TIME_DISTRIBUTIONS:
      raise ValueError(f"time_distribution must be one of {TIME_DISTRIBUTIONS}, got {kind!r}")
    return cls(time if kind == "beta" and time.learns_dt else None)

  def from_noise(self, eps: jax.Array, key: jax.Array, mean: jax.Array, log_std: jax.Array):
    """A reparameterised sample and its log-density from standard-normal draws ``eps`` (the
    Gaussian entries) and ``key`` (the Beta time action's own draw)."""
    action, log_prob = tanh_gaussian_entries(eps, mean, log_std)
    if self.time is None:
      return action, jnp.sum(log_prob, axis=-1)
    time = self.time
    a, b = beta_params(time.time_action(mean), time.time_action(log_std))
    u = jax.random.beta(jax.random.fold_in(key, 1), a, b, dtype=mean.dtype)
    t = 2.0 * jnp.clip(u, _U_EPS, 1.0 - _U_EPS) - 1.0
    action = time.with_time_action(action, t)
    log_prob = time.with_time_action(log_prob, beta_log_prob(t, a, b))
    return action, jnp.sum(log_prob, axis=-1)

  def sample(self, key: jax.Array, mean: jax.Array, log_std: jax.Array):
    """A reparameterised sample of full actions and its log-density."""
    return self.from_noise(jax.random.normal(key, mean.shape, mean.dtype), key, mean, log_std)

  def deterministic(self, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """tanh(mean) torques; the time action tanh(mean) too, or the Beta's mode."""
    action = jnp.tanh(mean)
    if self.time is None:
      return action
    mode = jax.nn.sigmoid(self.time.time_action(mean))
    return self.time.with_time_action(action, 2.0 * mode - 1.0)

  def mean_time_action(self, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """The Beta time action's mean, 2·a/(a + b) − 1, of its entry's outputs."""
    a, b = beta_params(mean, log_std)
    return 2.0 * a / (a + b) - 1.0
