"""Contextual Δ: one policy for every budget (``--target-decision-dt-range LO HI``).

Each training episode draws its target mean decision time Δ log-uniformly from [LO, HI]. The
networks see it as one more observation entry, x = log(Δ/Δ_c) / log(HI/Δ_c) ∈ [-1, 1] with
Δ_c = √(LO·HI), appended to the env's observation before the normaliser; so every replayed
transition carries the Δ its decision was taken under, and the losses read it back
(``target_of``). λ is a function of Δ: one multiplier per bin of x (``bins`` equal bins over
[-1, 1]), each updated from the decisions taken under the Δs of its bin, and λ(Δ) their
piecewise-linear interpolation between the bin centres (constant beyond the outer centres). The
deployed policy takes Δ at run time, inside the range or beyond it.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class Context:
  lo: float  # the shortest Δ trained on (s)
  hi: float  # the longest (s)
  bins: int  # λ's bins over log Δ

  @property
  def centre(self) -> float:
    return math.sqrt(self.lo * self.hi)

  @property
  def half_log(self) -> float:
    """log(HI/Δ_c): x is ±1 at the range's ends."""
    return max(math.log(self.hi / self.centre), 1e-12)

  def feature(self, target) -> jax.Array:
    """x of each Δ in ``target`` (s)."""
    return (jnp.log(jnp.asarray(target, jnp.float32) / self.centre) / self.half_log).astype(jnp.float32)

  def target_of(self, obs: jax.Array) -> jax.Array:
    """Δ (s) of observations that carry it (their last entry, as ``observe`` put it)."""
    return (self.centre * jnp.exp(obs[..., -1].astype(jnp.float32) * self.half_log)).astype(jnp.float32)

  def observe(self, obs: jax.Array, target) -> jax.Array:
    """``obs`` with x of ``target`` appended (``target`` broadcasts over the batch)."""
    x = jnp.broadcast_to(self.feature(target), obs.shape[:-1]).astype(obs.dtype)
    return jnp.concatenate([obs, x[..., None]], axis=-1)

  def draw(self, key: jax.Array, shape) -> jax.Array:
    """Δs (s) drawn log-uniformly from [LO, HI]."""
    x = jax.random.uniform(key, shape, jnp.float32, -1.0, 1.0)
    return (self.centre * jnp.exp(x * self.half_log)).astype(jnp.float32)

  def grid(self, count: int) -> np.ndarray:
    """``count`` Δs log-spaced from LO to HI (the middle one, Δ_c, for ``count`` = 1)."""
    if count == 1:
      return np.array([self.centre], np.float32)
    return np.geomspace(self.lo, self.hi, count).astype(np.float32)

  def bin_centres(self) -> np.ndarray:
    return (-1.0 + (2.0 * np.arange(self.bins) + 1.0) / self.bins).astype(np.float32)

  def bin_of(self, target) -> jax.Array:
    """λ's bin of each Δ (Δs beyond the range fall in the outer bins)."""
    x = self.feature(target)
    return jnp.clip(jnp.floor((x + 1.0) * 0.5 * self.bins), 0, self.bins - 1).astype(jnp.int32)

  def lam(self, lam_bins: jax.Array, target) -> jax.Array:
    """λ(Δ) of each Δ in ``target`` from the bins' multipliers (interpolated in x)."""
    return jnp.interp(self.feature(target), jnp.asarray(self.bin_centres()), lam_bins).astype(jnp.float32)

  def bin_sums(self, ratio: jax.Array, target, mask) -> jax.Array:
    """(bins, 2): Σ ``ratio`` and the count of the masked entries of each Δ's bin."""
    weight = jax.nn.one_hot(self.bin_of(target), self.bins, dtype=jnp.float32) * jnp.asarray(mask, jnp.float32)[..., None]
    return jnp.stack([jnp.sum(weight * ratio.astype(jnp.float32)[..., None], axis=0), jnp.sum(weight, axis=0)], -1)


def of(target_range, bins: int):
  """The ``Context`` of a run's ``target_decision_dt_range`` (None: no contextual Δ)."""
  if target_range is None:
    return None
  lo, hi = (float(v) for v in target_range)
  return Context(lo=lo, hi=hi, bins=int(bins))
