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
from envs.episode import Core, Layer, episode_layers

PROBE_CONFIG = dict(sim_dt_ori=0.025, sim_dt_min=0.005, sim_dt_max=0.05, frame_skip=4,
                    episode_seconds=4.0, target_decision_dt=0.1)


class ProbeDynamics:
  """The point and its target: the probe's ``Dynamics`` (no episode logic)."""
  omega = 2 * jnp.pi * 3.0
  v_max = 25.0
  name, ctrl_size, observation_size, dtype = "probe", 1, 4, jnp.float32

  def __init__(self, config: EnvConfig):
    self.config = config

  def _target(self, t, phase):
    return jnp.sin(self.omega * t + phase)

  def _observe(self, x, t, phase):
    angle = self.omega * t + phase
    return jnp.stack([x - jnp.sin(angle), jnp.cos(angle), jnp.sin(angle), x]).astype(jnp.float32)

  def initial(self, key: jax.Array) -> Core:
    key_x, key_phase = jax.random.split(key)
    x = jax.random.uniform(key_x, (), minval=-0.1, maxval=0.1)
    phase = jax.random.uniform(key_phase, (), minval=0.0, maxval=2 * jnp.pi)
    data = {"x": x, "t": jnp.zeros(()), "phase": phase}
    return Core(data=data, obs=self._observe(x, data["t"], phase), info={})

  def advance(self, core: Core, ctrl: jax.Array, sim_dt: jax.Array):
    n = self.config.frame_skip
    x0, t0, phase = core.data["x"], core.data["t"], core.data["phase"]
    velocity = self.v_max * jnp.clip(ctrl[0], -1.0, 1.0)
    k = jnp.arange(1, n + 1)
    err = x0 + velocity * k * sim_dt - self._target(t0 + k * sim_dt, phase)
    r_ori = jnp.mean(jnp.maximum(1.0 - 10.0 * err**2, -1.0))
    decision_dt = n * sim_dt
    x1, t1 = x0 + velocity * decision_dt, t0 + decision_dt
    healthy = jnp.abs(err[-1]) <= 2.0
    core = Core(data={"x": x1, "t": t1, "phase": phase}, obs=self._observe(x1, t1, phase), info={})
    return core, r_ori, healthy, jnp.ones((), bool)


class TrackingProbe(Layer):
  """A cheap stand-in for an MJX task under the same episode layers, for testing the learner."""

  def __init__(self, mode: str = "constrained", **overrides):
    config = EnvConfig(mode=mode, **{**PROBE_CONFIG, **overrides}).validate()
    super().__init__(episode_layers(ProbeDynamics(config)))
