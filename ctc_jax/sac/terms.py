"""What the losses need from the env and the mode: the time penalty, the per-decision discount,
the entropy weight, λ, and the networks' normalised input."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ctc_jax import normalizer as obs_norm
from ctc_jax.deployed import held_target
from ctc_jax.sac import losses
from ctc_jax.sac import returns
from ctc_jax.sac.config import TrainConfig
from ctc_jax.spec import EnvSpec
from ctc_jax.sac.state import Learner


class Terms:
  """What the losses need from the env and the mode: penalty(δ), entropy weight, λ, normalising."""

  def __init__(self, config: TrainConfig, spec: EnvSpec):
    self.config, self.spec, self.constrained = config, spec, spec.constrained

  def normalize(self, normalizer, obs):
    return obs_norm.network_input(normalizer, obs, self.config.sac.normalize_observations)

  def target(self, obs: jax.Array):
    """Each sample's Δ (s) under contextual Δ, read from its (raw) observation; else None: the
    env's Δ for all."""
    return None if self.spec.context is None else self.spec.context.target_of(obs)

  def penalty(self, action: jax.Array, target=None) -> jax.Array:
    """penalty(δ) = n·δ/Δ − 1 of the time action (zeros in mdp mode); Δ: each sample's ``target``
    (contextual Δ) or the env's."""
    if not self.spec.time.learns_dt:
      return jnp.zeros(action.shape[:-1], jnp.float32)
    return losses.time_penalty(self.spec.time.decision_dt(action), held_target(self.spec.time, target))

  def discount(self, decision_dt: jax.Array) -> jax.Array:
    """γ^(n·δ/Δ_ref) of decisions of ``decision_dt`` s (γ in mdp mode)."""
    return losses.decision_discount(self.config.sac.gamma, decision_dt, self.spec.time.decision_dt_ori,
                                    self.spec.time.learns_dt)

  def decision_penalty(self, decision_dt: jax.Array, target=None) -> jax.Array:
    """penalty = n·δ/Δ − 1 of decisions of ``decision_dt`` s (zeros in mdp mode)."""
    if not self.spec.time.learns_dt:
      return jnp.zeros_like(decision_dt)
    return losses.time_penalty(decision_dt, held_target(self.spec.time, target))

  def window_penalty(self, batch: returns.Batch):
    """The discounted penalties inside an n-step window (None for one-step returns: no term)."""
    return batch.penalty if self.config.sac.n_step > 1 else None

  def entropy_weight(self, action: jax.Array):
    """w in −w·α·logπ: n·δ/Δ_ref per unit of time (``entropy_per_time``), else 1 per decision."""
    if not (self.config.sac.entropy_per_time and self.spec.time.learns_dt):
      return 1.0
    return self.spec.time.decision_dt(action) / self.spec.time.decision_dt_ori

  def lam(self, learner: Learner, target=None) -> jax.Array:
    """λ (0 with λ off); under contextual Δ, λ(Δ) of each sample's ``target`` (the bins' λ
    without one)."""
    if not self.constrained:
      return jnp.zeros((), jnp.float32)
    if self.spec.context is None or target is None:
      return learner.dual.lam
    return self.spec.context.lam(learner.dual.lam, target)
