"""Running mean/variance of observations (Chan et al.'s parallel merge), kept in the train state."""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class NormalizerState:
  mean: jax.Array
  var: jax.Array
  count: jax.Array  # float32: observations seen (starts at a tiny epsilon)


def init(size: int) -> NormalizerState:
  return NormalizerState(mean=jnp.zeros((size,), jnp.float32), var=jnp.ones((size,), jnp.float32),
                         count=jnp.full((), 1e-4, jnp.float32))


def update(state: NormalizerState, batch: jax.Array) -> NormalizerState:
  """Merges a (batch, size) array of observations into the running statistics.

  A feature whose merged mean or variance is not finite keeps its statistics: one observation
  past float32's range when squared (a state diverging while still finite, which the envs' blow-up
  check does not catch) would otherwise set its variance to inf for the rest of the run."""
  batch = batch.astype(jnp.float32)
  n = jnp.asarray(batch.shape[0], jnp.float32)
  batch_mean = batch.mean(axis=0)
  batch_var = batch.var(axis=0)
  total = state.count + n
  delta = batch_mean - state.mean
  mean = state.mean + delta * (n / total)
  var = (state.var * state.count + batch_var * n + delta**2 * (state.count * n / total)) / total
  finite = jnp.isfinite(mean) & jnp.isfinite(var)
  return NormalizerState(mean=jnp.where(finite, mean, state.mean), var=jnp.where(finite, var, state.var),
                         count=total)


def normalize(state: NormalizerState, obs: jax.Array, clip: float = 10.0) -> jax.Array:
  return jnp.clip((obs - state.mean) / jnp.sqrt(state.var + 1e-8), -clip, clip)


def network_input(state: NormalizerState, obs: jax.Array, enabled: bool) -> jax.Array:
  """What the networks see: ``obs`` normalised by ``state`` (where ``enabled``) or as it is, in float32."""
  return (normalize(state, obs) if enabled else obs).astype(jnp.float32)
