"""The continuous-time-controlled MJX environment: a task's dynamics with a per-element physics
timestep, under the shared episode layers of ``envs/episode.py``.

Per decision, for one batch element (``jax.vmap`` over elements gives each its own δ):
  1. δ = sim_dt_from_action(time action) in the CTC modes (δ_ori in ``mdp``);
  2. ``frame_skip`` MJX steps with ``opt.timestep = δ`` (frame_skip stays static);
  3. reward r_ori·δ/δ_ori (paper App. A), velocities over the real duration frame_skip·δ;
  4. terminal on the task's unhealthy rule or a non-finite state (or, ``warp``, an overflowed
     contact list), truncation once physical time reaches H; either one ends the episode and the
     element is reset inside the same call.
Steps 2 and the task's terms are ``MjxDynamics``; δ, the reward scale, 4 and the bookkeeping are
the layers.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

from envs import backend as mjx_backend
from envs import mjx_linesearch
from envs.base import MujocoTask
from envs.config import EnvConfig
from envs.episode import Core, Layer, episode_layers
from envs.state import EnvState


class MjxDynamics:
  """A ``MujocoTask``'s decision: ``frame_skip`` MJX steps at a traced δ, then its terms."""

  def __init__(self, task: MujocoTask, config: EnvConfig):
    self.task, self.config, self.name = task, config, task.name
    self.dtype = task.data0.qpos.dtype
    self.ctrl_size = task.action_size
    self.observation_size = int(task.observe_reset(task.init_qpos, task.init_qvel).shape[-1])

  def at(self, qpos: jax.Array, qvel: jax.Array) -> Core:
    # Only qpos, qvel, time, ctrl, act and the solver warm start carry into the next mjx.step;
    # every other field is recomputed there, so no mjx.forward is spent on a reset (Gymnasium's
    # mj_resetData + set_state leaves the same carried values). Derived fields (xpos, contacts)
    # keep the model's reference pose until the first decision.
    task = self.task
    data = task.data0.replace(qpos=qpos.astype(self.dtype), qvel=qvel.astype(self.dtype))
    return Core(data=data, obs=task.observe_reset(qpos, qvel).astype(self.dtype),
                info={"position": task.position_reset(qpos).astype(self.dtype)})

  def initial(self, key: jax.Array) -> Core:
    return self.at(*self.task.sample_reset(key))

  def integrate(self, data: mjx.Data, ctrl: jax.Array, sim_dt: jax.Array) -> mjx.Data:
    """``frame_skip`` physics steps at timestep ``sim_dt`` (a traced, per-element value)."""
    return self._integrate(data, ctrl, sim_dt)[0]

  def _integrate(self, data, ctrl, sim_dt):
    """(data after the frames, whether a frame overflowed a ``warp`` buffer)."""
    model = self.task.model.tree_replace({"opt.timestep": sim_dt})
    data = mjx_backend.clear_overflow(data.replace(ctrl=ctrl.astype(self.dtype)))

    def frame(d, _):
      return mjx.step(model, d), None

    # Both are read while the scan traces mjx.step: the line search's loop, and the precision of
    # every matrix product (EnvConfig.physics_precision: float32, not TF32, on a GPU).
    with (mjx_linesearch.use(self.config.linesearch),
          self.config.physics_precision()):
      data, _ = jax.lax.scan(frame, data, None, length=self.config.frame_skip)
      if self.task.needs_cfrc_ext:
        # Gymnasium calls mj_rnePostConstraint after the frames so cfrc_ext is current.
        data = mjx_backend.post_constraint(model, data)
    return data, mjx_backend.overflowed(data)

  def advance(self, core: Core, ctrl: jax.Array, sim_dt: jax.Array):
    task = self.task
    data, overflow = self._integrate(core.data, ctrl, sim_dt)
    position = task.position(data)
    velocity = (position - core.info["position"]) / (self.config.frame_skip * sim_dt)
    healthy = task.healthy(data)
    r_ori, _ = task.reward(velocity, data, ctrl, healthy)
    obs = task.observe(data)
    finite = (jnp.isfinite(data.qpos).all() & jnp.isfinite(data.qvel).all()
              & jnp.isfinite(obs).all() & jnp.isfinite(r_ori) & ~overflow)
    return Core(data=data, obs=obs, info={**core.info, "position": position}), r_ori, healthy, finite


class CTCEnv(Layer):
  """``reset(key) -> EnvState`` and ``step(state, action) -> EnvState`` for a single element;
  ``task``, ``config``, ``sim_dt(action)`` and ``integrate`` come from the layers below."""

  def __init__(self, task: MujocoTask, config: EnvConfig):
    super().__init__(episode_layers(MjxDynamics(task, config.validate())))

  @property
  def task(self) -> MujocoTask:
    return self.dynamics.task

  @property
  def return_thresholds(self) -> tuple[float, ...]:
    """The task's returns whose first crossing a run's summary times."""
    return self.task.return_thresholds

  @property
  def cpu_env_chunk(self) -> int:
    """The task's chunk of envs per vmapped step on a CPU (``MujocoTask.cpu_env_chunk``)."""
    return self.task.cpu_env_chunk

  def integrate(self, data: mjx.Data, ctrl: jax.Array, sim_dt: jax.Array) -> mjx.Data:
    return self.dynamics.integrate(data, ctrl, sim_dt)

  def reset_to(self, qpos: jax.Array, qvel: jax.Array, key: jax.Array | None = None) -> EnvState:
    """Starts an episode from the given (qpos, qvel); ``key`` seeds the later auto-resets."""
    key = jax.random.PRNGKey(0) if key is None else key
    return self.state_at(self.dynamics.at(qpos, qvel), key)
