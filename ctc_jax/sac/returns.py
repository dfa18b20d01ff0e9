"""What the critic target is built from: one stored decision, or an n-step window of them.

An n-step return sums the rewards of up to n consecutive decisions of one episode, each discounted
by the decisions before it, γ^(n·δ/Δ_ref) per decision, so the bootstrap's discount is the product
of the window's. The sum stops after a terminal decision (no bootstrap), after a truncation or a
blow-up cut (bootstrap from that decision's true final observation) and at the newest stored
decision; it never runs across an auto-reset. As in FastTD3's and SBX's n-step SAC, the entropy
terms of the decisions inside the window are left out: they were sampled by older policies.
"""

from __future__ import annotations

from typing import Callable

import flax.struct
import jax
import jax.numpy as jnp

from ctc_jax.replay import Transition


@flax.struct.dataclass
class Batch:
  """A batch of (n-step) transitions for Eq. 11, leaves (batch, ...)."""
  obs: jax.Array  # s of the window's first decision
  action: jax.Array  # that decision's action
  reward: jax.Array  # Σ_j (Π_{i<j} d_i)·r_j over the decisions used
  next_obs: jax.Array  # the true s' after the last decision used
  terminal: jax.Array  # float32 1/0: the last decision used was terminal (no bootstrap)
  discount: jax.Array  # Π_i d_i over the decisions used: the bootstrap's discount
  penalty: jax.Array  # Σ_{j≥1} (Π_{i<j} d_i)·penalty(n·δ_j): the constraint terms inside the window


def one_step(transition: Transition, discount: Callable) -> Batch:
  """``transition`` as a batch of one-decision returns; ``discount(decision_dt)`` is γ^(n·δ/Δ_ref)."""
  return Batch(obs=transition.obs, action=transition.action, reward=transition.reward,
               next_obs=transition.next_obs, terminal=transition.terminal,
               discount=discount(transition.decision_dt), penalty=jnp.zeros_like(transition.reward))


def n_step(window: Transition, available: jax.Array, discount: Callable, penalty: Callable) -> Batch:
  """The n-step batch of ``window`` (leaves (n, batch, ...): decision j of each window at index j)
  where ``available`` (n, batch) marks the decisions stored (a prefix of each window, the first
  always). ``discount(decision_dt)`` is a decision's γ^(n·δ/Δ_ref), ``penalty(decision_dt)`` its
  constraint term n·δ/Δ − 1 (λ multiplies it in the target)."""
  d = discount(window.decision_dt)  # (n, batch)
  # decision j is used if stored and no decision before it ended the episode
  ended_before = jnp.cumsum(window.done, axis=0) - window.done
  used = (available & (ended_before == 0)).astype(d.dtype)
  weight = jnp.cumprod(jnp.concatenate([jnp.ones_like(d[:1]), d[:-1]]), axis=0)  # Π_{i<j} d_i
  last = jnp.sum(used, axis=0).astype(jnp.int32) - 1
  pick = lambda x: jnp.take_along_axis(x, last.reshape((1, -1) + (1,) * (x.ndim - 2)), axis=0)[0]
  inner = used.at[0].set(0.0)  # Eq. 11 counts a decision's own constraint term in the value before it
  return Batch(obs=window.obs[0], action=window.action[0],
               reward=jnp.sum(used * weight * window.reward, axis=0),
               next_obs=pick(window.next_obs), terminal=pick(window.terminal),
               discount=pick(weight * d),
               penalty=jnp.sum(inner * weight * penalty(window.decision_dt), axis=0))
