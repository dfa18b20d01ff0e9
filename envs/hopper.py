"""Gymnasium ``Hopper-v5`` in MJX (default arguments of the v5 constructor)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

from envs.base import MujocoTask
from envs.config import EnvConfig


class Hopper(MujocoTask):
  name = "hopper"
  xml_file = "hopper.xml"
  default_config = EnvConfig(sim_dt_ori=0.002, sim_dt_min=0.00064, sim_dt_max=0.0064,
                             frame_skip=4, episode_seconds=8.0, target_decision_dt=0.008)
  return_thresholds = (1000.0, 2000.0, 3000.0, 3500.0)

  forward_reward_weight = 1.0
  ctrl_cost_weight = 1e-3
  healthy_reward = 1.0
  healthy_state_range = (-100.0, 100.0)
  healthy_z_range = (0.7, float("inf"))
  healthy_angle_range = (-0.2, 0.2)
  reset_noise_scale = 5e-3

  def sample_reset(self, key):
    key_qpos, key_qvel = jax.random.split(key)
    s = self.reset_noise_scale
    qpos = self.init_qpos + jax.random.uniform(key_qpos, self.init_qpos.shape, minval=-s, maxval=s)
    qvel = self.init_qvel + jax.random.uniform(key_qvel, self.init_qvel.shape, minval=-s, maxval=s)
    return qpos, qvel

  def observe_reset(self, qpos, qvel):
    return jnp.concatenate([qpos[1:], jnp.clip(qvel, -10.0, 10.0)])

  def observe(self, data: mjx.Data):
    return self.observe_reset(data.qpos, data.qvel)

  def position(self, data: mjx.Data):
    return data.qpos[:1]

  def position_reset(self, qpos):
    return qpos[:1]

  def _healthy_pose(self, qpos):
    z, angle = qpos[1], qpos[2]
    (z_lo, z_hi), (a_lo, a_hi) = self.healthy_z_range, self.healthy_angle_range
    return (z_lo < z) & (z < z_hi) & (a_lo < angle) & (angle < a_hi)

  def healthy(self, data: mjx.Data):
    state = jnp.concatenate([data.qpos, data.qvel])[2:]
    lo, hi = self.healthy_state_range
    return jnp.all((lo < state) & (state < hi)) & self._healthy_pose(data.qpos)

  def reward(self, velocity, data, ctrl, healthy):
    forward = self.forward_reward_weight * velocity[0]
    survive = healthy * self.healthy_reward
    ctrl_cost = self.ctrl_cost_weight * jnp.sum(jnp.square(ctrl))
    return forward + survive - ctrl_cost, {"x_velocity": velocity[0]}
