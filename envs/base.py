"""The task contract every MJX port implements, and the MJCF loading they share.

A task is Gymnasium's physics, observation, reward terms, healthy rule and reset noise, written as
pure functions of ``mjx.Data``. It knows nothing about the time action, episodes or resets:
``envs.ctc.MjxDynamics`` runs its decision at a given δ, and the layers of ``envs/episode.py`` add
the time action, blow-up guard, episode totals, time limit and auto-reset.
"""

from __future__ import annotations

import abc
import importlib.util
import os
from typing import Any, ClassVar

import jax
import jax.numpy as jnp
import mujoco
from mujoco import mjx

from envs import backend as mjx_backend
from envs import mjx_contact, physics
from envs.config import EnvConfig


def gymnasium_asset(xml_file: str) -> str:
  """Path of an MJCF model shipped with the installed gymnasium package (loaded unchanged)."""
  # Found without importing gymnasium.envs.mujoco, which pulls in its renderer's dependencies.
  spec = importlib.util.find_spec("gymnasium")
  if spec is None or not spec.submodule_search_locations:
    raise ImportError("gymnasium is not installed; it provides the MJCF models (pip install gymnasium)")
  root = list(spec.submodule_search_locations)[0]
  path = os.path.join(root, "envs", "mujoco", "assets", xml_file)
  if not os.path.exists(path):
    raise FileNotFoundError(f"gymnasium does not ship {xml_file} (looked in {path})")
  return path


class MujocoTask(abc.ABC):
  """One Gymnasium MuJoCo task ported to MJX (the ``*-v5`` version)."""

  name: ClassVar[str]
  xml_file: ClassVar[str]
  default_config: ClassVar[EnvConfig]
  return_thresholds: ClassVar[tuple[float, ...]] = ()
  """Returns whose first crossing a run's summary times (the learning goals of the task)."""
  cpu_env_chunk: ClassVar[int] = 16
  """On a CPU, batches above twice this are stepped in chunks of half this to this many envs
  (``ImplConfig.env_chunk``): past 16-32 envs a vmapped solver's arrays outgrow the caches."""

  def __init__(self, physics_profile: str = "exact", backend: str = "jax", max_worlds: int = 1):
    # Before anything is traced: contact frames as C MuJoCo builds them (README, "Deviations").
    mjx_contact.use_c_mujoco_plane_capsule_frame()
    self.mj_model = mujoco.MjModel.from_xml_path(gymnasium_asset(self.xml_file))
    self.profile = physics.get(self.name, physics_profile)
    self.profile.apply(self.mj_model)
    self.model, self.data0 = mjx_backend.put(self.mj_model, backend, self.needs_cfrc_ext, max_worlds)
    # Gymnasium's init_qpos / init_qvel: the model's reference pose at rest.
    self.init_qpos = jnp.asarray(self.mj_model.qpos0)
    self.init_qvel = jnp.zeros(self.mj_model.nv)

  @property
  def action_size(self) -> int:
    return self.mj_model.nu

  def in_contact(self, data: mjx.Data, geom_a: str, geom_b: str) -> jax.Array:
    """Whether the named geoms touch (a contact between them with negative distance) in ``data``."""
    a, b = (mujoco.mj_name2id(self.mj_model, mujoco.mjtObj.mjOBJ_GEOM, g) for g in (geom_a, geom_b))
    c = mjx_backend.contacts(data)
    pair = ((c.geom[:, 0] == a) & (c.geom[:, 1] == b)) | ((c.geom[:, 0] == b) & (c.geom[:, 1] == a))
    return jnp.any(pair & (c.dist < 0))

  needs_cfrc_ext: ClassVar[bool] = False
  """Whether ``observe``/``reward`` read ``cfrc_ext`` (then ``rne_postconstraint`` runs per decision)."""

  @abc.abstractmethod
  def sample_reset(self, key: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(qpos, qvel) of a new episode, with Gymnasium's reset noise."""

  @abc.abstractmethod
  def observe(self, data: mjx.Data) -> jax.Array:
    """Gymnasium's observation of a state after a decision."""

  @abc.abstractmethod
  def observe_reset(self, qpos: jax.Array, qvel: jax.Array) -> jax.Array:
    """Gymnasium's observation right after ``set_state`` (no decision taken yet)."""

  @abc.abstractmethod
  def position(self, data: mjx.Data) -> jax.Array:
    """The position whose change over a decision gives the forward velocity."""

  @abc.abstractmethod
  def position_reset(self, qpos: jax.Array) -> jax.Array:
    """``position`` of a freshly reset state."""

  @abc.abstractmethod
  def healthy(self, data: mjx.Data) -> jax.Array:
    """Gymnasium's ``is_healthy`` (an unhealthy state ends the episode as terminal)."""

  @abc.abstractmethod
  def reward(self, velocity: jax.Array, data: mjx.Data, ctrl: jax.Array,
             healthy: jax.Array) -> tuple[jax.Array, dict[str, Any]]:
    """Gymnasium's reward r_ori for one decision and its terms; ``velocity`` is measured over
    the decision's real duration."""
