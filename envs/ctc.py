"""The continuous-time-controlled environment: one MJX task whose physics timestep is an action.

Per decision, for one batch element (``jax.vmap`` over elements gives each its own δ):
  1. δ = sim_dt_from_action(action[-1]) in the CTC modes (δ_ori in ``mdp``);
  2. ``frame_skip`` MJX steps with ``opt.timestep = δ`` (frame_skip stays static);
  3. reward r_ori·δ/δ_ori (paper App. A), velocities over the real duration frame_skip·δ;
  4. terminal on the task's unhealthy rule or a non-finite state, truncation once physical time
     reaches H; either one ends the episode and the element is reset inside the same call.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco import mjx

from envs.base import MujocoTask
from envs.config import EnvConfig
from envs.state import EnvState, EpisodeStats


def _where(cond, a, b):
  return jax.tree.map(lambda x, y: jnp.where(cond, x, y), a, b)


class CTCEnv:
  """``reset(key) -> EnvState`` and ``step(state, action) -> EnvState`` for a single element."""

  def __init__(self, task: MujocoTask, config: EnvConfig):
    self.task = task
    self.config = config.validate()
    self.dtype = task.data0.qpos.dtype

  @property
  def name(self) -> str:
    return self.task.name

  @property
  def action_size(self) -> int:
    """Torques, plus one time action in the CTC modes (the last entry, in [-1, 1])."""
    return self.task.action_size + int(self.config.learns_dt)

  @property
  def observation_size(self) -> int:
    return int(self.task.observe_reset(self.task.init_qpos, self.task.init_qvel).shape[-1])

  # -- resets ---------------------------------------------------------------------------------

  def _data_at(self, qpos: jax.Array, qvel: jax.Array) -> mjx.Data:
    # Only qpos, qvel, time, ctrl, act and the solver warm start carry into the next mjx.step;
    # every other field is recomputed there, so no mjx.forward is spent on a reset (Gymnasium's
    # mj_resetData + set_state leaves the same carried values). Derived fields (xpos, contacts)
    # keep the model's reference pose until the first decision.
    return self.task.data0.replace(qpos=qpos.astype(self.dtype), qvel=qvel.astype(self.dtype))

  def reset_to(self, qpos: jax.Array, qvel: jax.Array, key: jax.Array | None = None) -> EnvState:
    """Starts an episode from the given (qpos, qvel); ``key`` seeds the later auto-resets."""
    key = jax.random.PRNGKey(0) if key is None else key
    zero_f = jnp.zeros((), self.dtype)
    zero_b = jnp.zeros((), bool)
    zero_i = jnp.zeros((), jnp.int32)
    obs = self.task.observe_reset(qpos, qvel).astype(self.dtype)
    return EnvState(
        data=self._data_at(qpos, qvel), obs=obs, final_obs=obs, reward=zero_f,
        terminal=zero_b, truncation=zero_b, nonfinite=zero_b,
        sim_dt=jnp.asarray(self.config.sim_dt_ori, self.dtype),
        decision_dt=jnp.asarray(self.config.decision_dt_ori, self.dtype),
        episode=EpisodeStats.zeros(self.dtype), last_episode=EpisodeStats.zeros(self.dtype),
        episodes_done=zero_i, blowups=zero_i, key=key,
        info={"position": self.task.position_reset(qpos).astype(self.dtype)})

  def reset(self, key: jax.Array) -> EnvState:
    key_noise, key_next = jax.random.split(key)
    qpos, qvel = self.task.sample_reset(key_noise)
    return self.reset_to(qpos, qvel, key_next)

  # -- one decision ---------------------------------------------------------------------------

  def sim_dt(self, action: jax.Array) -> jax.Array:
    if self.config.learns_dt:
      return self.config.sim_dt_from_action(action[-1]).astype(self.dtype)
    return jnp.asarray(self.config.sim_dt_ori, self.dtype)

  def integrate(self, data: mjx.Data, ctrl: jax.Array, sim_dt: jax.Array) -> mjx.Data:
    """``frame_skip`` physics steps at timestep ``sim_dt`` (a traced, per-element value)."""
    model = self.task.model.tree_replace({"opt.timestep": sim_dt})
    data = data.replace(ctrl=ctrl.astype(self.dtype))

    def frame(d, _):
      return mjx.step(model, d), None

    data, _ = jax.lax.scan(frame, data, None, length=self.config.frame_skip)
    if self.task.needs_cfrc_ext:
      # Gymnasium calls mj_rnePostConstraint after the frames so cfrc_ext is current.
      data = mjx.rne_postconstraint(model, data)
    return data

  def step(self, state: EnvState, action: jax.Array) -> EnvState:
    """One decision (paper Def. 3.2 with App. A's reward), with auto-reset."""
    cfg, task = self.config, self.task
    ctrl = action[: task.action_size]
    sim_dt = self.sim_dt(action)
    decision_dt = cfg.frame_skip * sim_dt
    data = self.integrate(state.data, ctrl, sim_dt)

    position = task.position(data)
    velocity = (position - state.info["position"]) / decision_dt
    healthy = task.healthy(data)
    r_ori, _ = task.reward(velocity, data, ctrl, healthy)
    next_obs = task.observe(data)
    finite = (jnp.isfinite(data.qpos).all() & jnp.isfinite(data.qvel).all()
              & jnp.isfinite(next_obs).all() & jnp.isfinite(r_ori))
    reward = jnp.where(finite, r_ori * (sim_dt / cfg.sim_dt_ori), 0.0).astype(self.dtype)

    terminal = ~(finite & healthy)
    episode = state.episode.advance(decision_dt, reward)
    truncation = ~terminal & cfg.time_limit_reached(episode.seconds)
    done = terminal | truncation

    key, key_reset = jax.random.split(state.key)
    qpos0, qvel0 = task.sample_reset(key_reset)
    data = _where(done, self._data_at(qpos0, qvel0), data)
    obs = jnp.where(done, task.observe_reset(qpos0, qvel0).astype(self.dtype), next_obs)
    position = jnp.where(done, task.position_reset(qpos0).astype(self.dtype), position)

    episode, last_episode = episode.roll(done, state.last_episode)
    return EnvState(
        data=data, obs=obs, final_obs=jnp.where(finite, next_obs, jnp.zeros_like(next_obs)),
        reward=reward, terminal=terminal, truncation=truncation, nonfinite=~finite,
        sim_dt=sim_dt, decision_dt=decision_dt,
        episode=episode, last_episode=last_episode,
        episodes_done=state.episodes_done + done.astype(jnp.int32),
        blowups=state.blowups + (~finite).astype(jnp.int32),
        key=key, info={**state.info, "position": position})
