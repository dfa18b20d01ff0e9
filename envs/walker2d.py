"""Gymnasium ``Walker2d-v5`` in MJX (default arguments of the v5 constructor, ``walker2d_v5.xml``)."""

from __future__ import annotations

from mujoco import mjx

from envs.config import EnvConfig
from envs.hopper import Hopper


class Walker2d(Hopper):
  """Hopper's observation, reward terms and reset noise; its own model and healthy rule."""

  name = "walker2d"
  xml_file = "walker2d_v5.xml"
  default_config = EnvConfig(sim_dt_ori=0.002, sim_dt_min=0.00064, sim_dt_max=0.0064,
                             frame_skip=4, episode_seconds=8.0, target_decision_dt=0.008)
  return_thresholds = (1000.0, 2000.0, 3000.0, 4000.0, 5000.0)

  healthy_z_range = (0.8, 2.0)
  healthy_angle_range = (-1.0, 1.0)

  def healthy(self, data: mjx.Data):
    # Walker2d-v5 has no bound on the rest of the state (Hopper's healthy_state_range).
    return self._healthy_pose(data.qpos)
