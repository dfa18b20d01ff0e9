"""Gymnasium ``Ant-v5`` in MJX (default arguments of the v5 constructor)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

from envs.base import MujocoTask
from envs.config import EnvConfig


def _cfrc_ext(data: mjx.Data) -> jax.Array:
  # MJX 3.17 keeps cfrc_ext among its implementation-specific fields (the top-level alias warns).
  return data._impl.cfrc_ext


class Ant(MujocoTask):
  name = "ant"
  xml_file = "ant.xml"
  # Δ = 0.05 s = n·δ_ori (the paper's table prints 0.1, which would force δ = δ_max everywhere).
  default_config = EnvConfig(sim_dt_ori=0.01, sim_dt_min=0.002, sim_dt_max=0.02,
                             frame_skip=5, episode_seconds=50.0, target_decision_dt=0.05)
  needs_cfrc_ext = True
  return_thresholds = (1000.0, 2000.0, 3000.0, 4000.0, 5000.0, 5500.0)
  # 14 dofs, up to 108 constraint rows: at 256 envs chunks of 8 stepped 1.4x faster than of 16,
  # and 32 envs 1.4x faster in chunks of 8 than as one vmap (the 2-core CPU)
  cpu_env_chunk = 8

  forward_reward_weight = 1.0
  ctrl_cost_weight = 0.5
  contact_cost_weight = 5e-4
  healthy_reward = 1.0
  main_body = 1  # torso
  healthy_z_range = (0.2, 1.0)
  contact_force_range = (-1.0, 1.0)
  reset_noise_scale = 0.1

  def sample_reset(self, key):
    key_qpos, key_qvel = jax.random.split(key)
    s = self.reset_noise_scale
    qpos = self.init_qpos + jax.random.uniform(key_qpos, self.init_qpos.shape, minval=-s, maxval=s)
    qvel = self.init_qvel + s * jax.random.normal(key_qvel, self.init_qvel.shape)
    return qpos, qvel

  def _contact_forces(self, cfrc_ext):
    return jnp.clip(cfrc_ext, *self.contact_force_range)

  def observe_reset(self, qpos, qvel):
    # After mj_resetData + mj_forward, cfrc_ext is zero (only mj_rnePostConstraint fills it).
    nbody = self.mj_model.nbody
    return jnp.concatenate([qpos[2:], qvel, jnp.zeros(((nbody - 1) * 6,), qpos.dtype)])

  def observe(self, data: mjx.Data):
    forces = self._contact_forces(_cfrc_ext(data))[1:].ravel()
    return jnp.concatenate([data.qpos[2:], data.qvel, forces])

  def position(self, data: mjx.Data):
    # xpos as mjx.step leaves it: computed before the last frame's integration, like C MuJoCo's.
    return data.xpos[self.main_body, :2]

  def position_reset(self, qpos):
    return qpos[:2]  # the torso's free joint: xpos = qpos[:3] after mj_forward

  def healthy(self, data: mjx.Data):
    state = jnp.concatenate([data.qpos, data.qvel])
    z_lo, z_hi = self.healthy_z_range
    return jnp.isfinite(state).all() & (z_lo <= data.qpos[2]) & (data.qpos[2] <= z_hi)

  def reward(self, velocity, data, ctrl, healthy):
    forward = self.forward_reward_weight * velocity[0]
    survive = healthy * self.healthy_reward
    ctrl_cost = self.ctrl_cost_weight * jnp.sum(jnp.square(ctrl))
    contact_cost = self.contact_cost_weight * jnp.sum(jnp.square(self._contact_forces(_cfrc_ext(data))))
    return forward + survive - ctrl_cost - contact_cost, {"x_velocity": velocity[0]}
