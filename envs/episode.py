"""The episode logic every CTC environment shares, as layers over a task's dynamics.

A task provides only its ``Dynamics``: a fresh episode's start from a key, and one decision of
``frame_skip`` physics steps at a given (per-element, traced) timestep δ. The layers, innermost
first, each one ``reset(key)`` / ``step(state, action)`` over the one below:

  DecisionCore   δ from the time action (δ_ori in ``mdp``), the dynamics' decision, reward
                 r_ori·δ/δ_ori (paper App. A), terminal on the task's unhealthy rule;
  BlowUpGuard    a non-finite state is terminal, pays 0, leaves final_obs zero and is counted;
  EpisodeTotals  the running episode's decisions, physical seconds and return;
  TimeLimit      truncation once the episode's physical time reaches H;
  AutoReset      an ended episode restarts inside the same call (its totals become last_episode).

``episode_layers(dynamics)`` stacks them; ``envs.CTCEnv`` (MJX) and ``envs.probe.TrackingProbe``
are that stack over their own dynamics.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp

from envs import backend as mjx_backend
from envs.config import EnvConfig
from envs.state import EnvState, EpisodeStats


class Core(NamedTuple):
  """What a task's dynamics carry from decision to decision."""
  data: Any  # the simulator state (mjx.Data, or the probe's dict)
  obs: jax.Array
  info: dict[str, Any]


class Dynamics(Protocol):
  config: EnvConfig
  name: str
  dtype: Any  # float dtype of the state and rewards
  ctrl_size: int  # torques per action (the time action, if any, comes after them)
  observation_size: int

  def initial(self, key: jax.Array) -> Core:
    """A fresh episode's start (the task's reset noise drawn from ``key``)."""

  def advance(self, core: Core, ctrl: jax.Array, sim_dt: jax.Array) -> tuple[Core, jax.Array, jax.Array, jax.Array]:
    """One decision: ``frame_skip`` physics steps at ``sim_dt``. Returns (core after it, r_ori,
    healthy, finite), ``finite`` false when the state, observation or reward is not finite."""


def _where(cond, a, b):
  return mjx_backend.map_states(lambda x, y: jnp.where(cond, x, y), a, b)


class DecisionCore:
  """One decision at the element's own δ; never ends an episode by itself except as unhealthy."""

  def __init__(self, dynamics: Dynamics):
    self.dynamics = dynamics
    self.config = dynamics.config.validate()
    self.name, self.dtype = dynamics.name, dynamics.dtype

  @property
  def action_size(self) -> int:
    """Torques, plus one time action in the CTC modes (the last entry, in [-1, 1])."""
    return self.dynamics.ctrl_size + int(self.config.learns_dt)

  @property
  def observation_size(self) -> int:
    return self.dynamics.observation_size

  def sim_dt(self, action: jax.Array) -> jax.Array:
    if self.config.learns_dt:
      return self.config.sim_dt_from_action(self.config.time_action(action)).astype(self.dtype)
    return jnp.asarray(self.config.sim_dt_ori, self.dtype)

  def state_at(self, core: Core, key: jax.Array) -> EnvState:
    """An episode's first state from ``core``; ``key`` seeds the later auto-resets."""
    zero_f, zero_b, zero_i = jnp.zeros((), self.dtype), jnp.zeros((), bool), jnp.zeros((), jnp.int32)
    return EnvState(
        data=core.data, obs=core.obs, final_obs=core.obs, reward=zero_f,
        terminal=zero_b, truncation=zero_b, nonfinite=zero_b,
        sim_dt=jnp.asarray(self.config.sim_dt_ori, self.dtype),
        decision_dt=jnp.asarray(self.config.decision_dt_ori, self.dtype),
        episode=EpisodeStats.zeros(self.dtype), last_episode=EpisodeStats.zeros(self.dtype),
        episodes_done=zero_i, blowups=zero_i, key=key, info=core.info)

  def reset(self, key: jax.Array) -> EnvState:
    key_core, key_next = jax.random.split(key)
    return self.state_at(self.dynamics.initial(key_core), key_next)

  def step(self, state: EnvState, action: jax.Array) -> EnvState:
    sim_dt = self.sim_dt(action)
    core, r_ori, healthy, finite = self.dynamics.advance(
        Core(state.data, state.obs, state.info), action[: self.dynamics.ctrl_size], sim_dt)
    reward = (r_ori * (sim_dt / self.config.sim_dt_ori)).astype(self.dtype)
    return state.replace(data=core.data, obs=core.obs, final_obs=core.obs, reward=reward,
                         terminal=~healthy, truncation=jnp.zeros((), bool), nonfinite=~finite,
                         sim_dt=sim_dt, decision_dt=self.config.frame_skip * sim_dt, info=core.info)


class Layer:
  """Passes ``reset`` and ``step`` (and every attribute it does not define) to the layer below."""

  def __init__(self, env):
    self.env = env

  def __getattr__(self, name):
    if name == "env":  # not yet set (e.g. while copying): no recursion
      raise AttributeError(name)
    return getattr(self.env, name)

  def reset(self, key: jax.Array) -> EnvState:
    return self.env.reset(key)

  def step(self, state: EnvState, action: jax.Array) -> EnvState:
    return self.env.step(state, action)


class BlowUpGuard(Layer):
  def step(self, state, action):
    new = self.env.step(state, action)
    bad = new.nonfinite
    return new.replace(reward=jnp.where(bad, 0.0, new.reward).astype(new.reward.dtype),
                       terminal=new.terminal | bad,
                       final_obs=jnp.where(bad, jnp.zeros_like(new.final_obs), new.final_obs),
                       blowups=state.blowups + bad.astype(jnp.int32))


class EpisodeTotals(Layer):
  def step(self, state, action):
    new = self.env.step(state, action)
    return new.replace(episode=state.episode.advance(new.decision_dt, new.reward))


class TimeLimit(Layer):
  def step(self, state, action):
    new = self.env.step(state, action)
    return new.replace(truncation=~new.terminal & self.config.time_limit_reached(new.episode.seconds))


class AutoReset(Layer):
  def step(self, state, action):
    new = self.env.step(state, action)
    done = new.terminal | new.truncation
    key, key_reset = jax.random.split(state.key)
    fresh = self.dynamics.initial(key_reset)
    episode, last_episode = new.episode.roll(done, state.last_episode)
    return new.replace(data=_where(done, fresh.data, new.data), obs=jnp.where(done, fresh.obs, new.obs),
                       info=_where(done, fresh.info, new.info), episode=episode,
                       last_episode=last_episode, episodes_done=state.episodes_done + done.astype(jnp.int32),
                       key=key)


def episode_layers(dynamics: Dynamics):
  """The full environment over ``dynamics``: every layer above, outermost AutoReset."""
  return AutoReset(TimeLimit(EpisodeTotals(BlowUpGuard(DecisionCore(dynamics)))))
