"""A pure-JAX probe environment with the CTCEnv contract and a per-decision time action.

A point at x tracks a target y(t) = sin(ω t + φ) that moves continuously in physical time.
Each decision holds the velocity v = v_max·a for n frames of δ each, and pays, per frame,
max(1 − 10·(x − y)², −1) measured at the frame's end (reward r_ori·δ/δ_ori as in App. A, r_ori the frame
mean). A constant velocity cannot follow a curved target, so longer decisions track worse: per
unit of physical time, finer δ earns more reward, and an unconstrained CTC policy should drift to
δ_min. Losing the target (|x − y| > 2) is terminal; H seconds truncate.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.config import EnvConfig
from envs.state import EnvState, EpisodeStats

PROBE_CONFIG = dict(sim_dt_ori=0.025, sim_dt_min=0.005, sim_dt_max=0.05, frame_skip=4,
                    episode_seconds=4.0, target_decision_dt=0.1)


class TrackingProbe:
  """A cheap stand-in for an MJX task (same EnvState contract), for testing the learner."""
  omega = 2 * jnp.pi * 3.0
  v_max = 25.0

  def __init__(self, mode: str = "constrained", **overrides):
    self.config = EnvConfig(mode=mode, **{**PROBE_CONFIG, **overrides}).validate()
    self.name = "probe"

  @property
  def action_size(self) -> int:
    return 1 + int(self.config.learns_dt)

  @property
  def observation_size(self) -> int:
    return 4

  def _target(self, t, phase):
    return jnp.sin(self.omega * t + phase)

  def _observe(self, x, t, phase):
    angle = self.omega * t + phase
    return jnp.stack([x - jnp.sin(angle), jnp.cos(angle), jnp.sin(angle), x]).astype(jnp.float32)

  def _fresh(self, key):
    key_x, key_phase = jax.random.split(key)
    x = jax.random.uniform(key_x, (), minval=-0.1, maxval=0.1)
    phase = jax.random.uniform(key_phase, (), minval=0.0, maxval=2 * jnp.pi)
    return {"x": x, "t": jnp.zeros(()), "phase": phase}

  def reset(self, key: jax.Array) -> EnvState:
    key_fresh, key_next = jax.random.split(key)
    data = self._fresh(key_fresh)
    obs = self._observe(data["x"], data["t"], data["phase"])
    zero_b, zero_i = jnp.zeros((), bool), jnp.zeros((), jnp.int32)
    return EnvState(data=data, obs=obs, final_obs=obs, reward=jnp.zeros(()), terminal=zero_b,
                    truncation=zero_b, nonfinite=zero_b, sim_dt=jnp.asarray(self.config.sim_dt_ori, jnp.float32),
                    decision_dt=jnp.asarray(self.config.decision_dt_ori, jnp.float32),
                    episode=EpisodeStats.zeros(), last_episode=EpisodeStats.zeros(),
                    episodes_done=zero_i, blowups=zero_i, key=key_next, info={})

  def step(self, state: EnvState, action: jax.Array) -> EnvState:
    cfg = self.config
    sim_dt = (cfg.sim_dt_from_action(action[-1]) if cfg.learns_dt
              else jnp.asarray(cfg.sim_dt_ori))
    decision_dt = cfg.frame_skip * sim_dt
    x0, t0, phase = state.data["x"], state.data["t"], state.data["phase"]
    velocity = self.v_max * jnp.clip(action[0], -1.0, 1.0)
    k = jnp.arange(1, cfg.frame_skip + 1)
    err = x0 + velocity * k * sim_dt - self._target(t0 + k * sim_dt, phase)
    reward = jnp.mean(jnp.maximum(1.0 - 10.0 * err**2, -1.0)) * sim_dt / cfg.sim_dt_ori
    x1, t1 = x0 + velocity * decision_dt, t0 + decision_dt
    next_obs = self._observe(x1, t1, phase)

    terminal = jnp.abs(err[-1]) > 2.0
    episode = state.episode.advance(decision_dt, reward)
    truncation = ~terminal & cfg.time_limit_reached(episode.seconds)
    done = terminal | truncation
    key, key_reset = jax.random.split(state.key)
    fresh = self._fresh(key_reset)
    data = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh,
                        {"x": x1, "t": t1, "phase": phase})
    obs = jnp.where(done, self._observe(fresh["x"], fresh["t"], fresh["phase"]), next_obs)
    episode, last_episode = episode.roll(done, state.last_episode)
    return EnvState(data=data, obs=obs, final_obs=next_obs, reward=reward, terminal=terminal,
                    truncation=truncation, nonfinite=jnp.zeros((), bool), sim_dt=sim_dt,
                    decision_dt=decision_dt, episode=episode, last_episode=last_episode,
                    episodes_done=state.episodes_done + done.astype(jnp.int32),
                    blowups=state.blowups, key=key, info={})
