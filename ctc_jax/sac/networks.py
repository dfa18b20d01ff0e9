"""Actor and twin critics (flax.linen). The actor gives (mean, log_std) per action entry, which
ctc_jax/sac/distributions.py reads as the policy's distribution; the env maps the time action to δ."""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from ctc_jax.sac import losses
from ctc_jax.sac.parts import SACConfig

LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0


class MLP(nn.Module):
  """ReLU MLP; ``layer_norm``: each hidden layer normalised before its ReLU (Dense, LayerNorm,
  ReLU), which keeps a large critic's features bounded at high update-to-data ratios."""
  hidden: Sequence[int]
  out: int
  layer_norm: bool = False

  @nn.compact
  def __call__(self, x):
    for size in self.hidden:
      x = nn.Dense(size)(x)
      if self.layer_norm:
        x = nn.LayerNorm()(x)
      x = nn.relu(x)
    return nn.Dense(self.out)(x)


class Actor(nn.Module):
  """obs -> (mean, log_std) of the pre-tanh Gaussian."""
  hidden: Sequence[int]
  action_size: int
  layer_norm: bool = False

  @nn.compact
  def __call__(self, obs):
    mean, raw = jnp.split(MLP(self.hidden, 2 * self.action_size, self.layer_norm)(obs), 2, axis=-1)
    # Smooth squash into [LOG_STD_MIN, LOG_STD_MAX] (no dead gradient at a hard clip).
    log_std = LOG_STD_MIN + 0.5 * (LOG_STD_MAX - LOG_STD_MIN) * (jnp.tanh(raw) + 1.0)
    return mean, log_std


@dataclasses.dataclass(frozen=True)
class ValueHead:
  """How a critic's output is read: one scalar Q (``bins`` = 0), or logits over ``bins`` atoms evenly
  spaced on [v_min, v_max] whose expectation is Q, trained by cross-entropy against the HL-Gauss
  distribution of the target (ctc_jax/sac/losses.py)."""
  bins: int = 0
  v_min: float = 0.0
  v_max: float = 0.0

  @property
  def outputs(self) -> int:
    return self.bins or 1

  def read(self, out: jax.Array) -> jax.Array:
    """The critic's raw output: Q (..., ) for a scalar head, logits (..., bins) otherwise."""
    return out if self.bins else out[..., 0]

  def q(self, values: jax.Array) -> jax.Array:
    """Q from what ``read`` gives: itself, or the expectation over the atoms."""
    if not self.bins:
      return values
    atoms = jnp.linspace(self.v_min, self.v_max, self.bins, dtype=values.dtype)
    return jnp.sum(jax.nn.softmax(values, axis=-1) * atoms, axis=-1)

  def loss(self, values: jax.Array, target: jax.Array) -> jax.Array:
    """Eq. 12 for a scalar head; cross-entropy against HL-Gauss of the target otherwise."""
    if not self.bins:
      return losses.critic_loss(values, target)
    return losses.categorical_critic_loss(values, losses.hl_gauss(target, self.v_min, self.v_max, self.bins))


class TwinCritic(nn.Module):
  """(obs, action) -> the critics' outputs, (num_critics, ...) (a scalar head's Q) or (num_critics,
  ..., bins) (logits; ``ValueHead``): one MLP vmapped over the critics, its parameters stacked on
  a leading axis, so each layer is one batched matmul for all of them."""
  hidden: Sequence[int]
  num_critics: int = 2
  layer_norm: bool = False
  head: ValueHead = ValueHead()

  @nn.compact
  def __call__(self, obs, action):
    x = jnp.concatenate([obs, action], axis=-1)
    ensemble = nn.vmap(MLP, variable_axes={"params": 0}, split_rngs={"params": True}, in_axes=None,
                       out_axes=0, axis_size=self.num_critics)
    return self.head.read(ensemble(self.hidden, self.head.outputs, self.layer_norm)(x))


@dataclasses.dataclass(frozen=True)
class Networks:
  """The pure apply functions and initialisers of actor and critic."""
  actor: Actor
  critic: TwinCritic

  def init(self, key: jax.Array, observation_size: int, action_size: int):
    key_actor, key_critic = jax.random.split(key)
    obs = jnp.zeros((1, observation_size), jnp.float32)
    act = jnp.zeros((1, action_size), jnp.float32)
    return self.actor.init(key_actor, obs), self.critic.init(key_critic, obs, act)

  @property
  def actor_apply(self) -> Callable:
    return self.actor.apply

  @property
  def critic_apply(self) -> Callable:
    """(params, obs, action) -> the critics' raw outputs (``TwinCritic``)."""
    return self.critic.apply

  @property
  def head(self) -> ValueHead:
    return self.critic.head

  def critic_q(self, critic_params, obs: jax.Array, action: jax.Array) -> jax.Array:
    """Q of each critic, (num_critics, ...)."""
    return self.head.q(self.critic_apply(critic_params, obs, action))

  def ensemble_apply(self, critic_params, x: jax.Array) -> jax.Array:
    """The critics' MLP on parameters stacked on a leading axis E (the critics' own, or
    several sets concatenated) and inputs ``x`` (E, B, d): raw outputs (E, B) or (E, B, bins),
    member e on ``x[e]``."""
    mlp = MLP(self.critic.hidden, self.head.outputs, self.critic.layer_norm)
    members = critic_params["params"]["VmapMLP_0"]
    return jax.vmap(lambda p, xe: self.head.read(mlp.apply({"params": p}, xe)))(members, x)


def make_networks(action_size: int, actor_hidden: Sequence[int], critic_hidden: Sequence[int],
                  actor_layer_norm: bool = False, critic_layer_norm: bool = False,
                  head: ValueHead = ValueHead()) -> Networks:
  return Networks(actor=Actor(tuple(actor_hidden), action_size, actor_layer_norm),
                  critic=TwinCritic(tuple(critic_hidden), layer_norm=critic_layer_norm, head=head))


def networks_of(config: SACConfig, action_size: int) -> Networks:
  """The networks a ``SACConfig`` describes, for an action of ``action_size``."""
  return make_networks(action_size, config.actor_hidden, config.critic_hidden,
                       config.actor_layer_norm, config.critic_layer_norm,
                       ValueHead(config.critic_bins, config.critic_v_min, config.critic_v_max))
