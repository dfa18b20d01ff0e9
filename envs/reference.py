"""Gymnasium's own (C MuJoCo, float64) environments as the reference for our MJX ports: random
rollouts for the parity tests, and CTC episodes (per-decision timestep) for policy transfer.

Needs gymnasium[mujoco] (the ``test`` extra); imported only by tests and experiments.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import numpy as np

GYM_IDS = {"hopper": "Hopper-v5", "walker2d": "Walker2d-v5", "ant": "Ant-v5"}


@dataclasses.dataclass
class Trajectory:
  qpos: np.ndarray  # [T+1, nq] states s_0..s_T
  qvel: np.ndarray
  warmstart: np.ndarray  # [T+1, nv] solver warm start carried into each step
  position: np.ndarray  # [T+1, k] the position the next step's velocity starts from
  actions: np.ndarray  # [T, nu]
  obs: np.ndarray  # [T+1, obs] obs[0] after reset, obs[t+1] after action t
  rewards: np.ndarray  # [T]
  terminated: np.ndarray  # [T]


def make_gym(gym_id: str):
  import gymnasium as gym
  return gym.make(gym_id).unwrapped


def _position(env, gym_id):
  if gym_id.startswith("Ant"):
    return env.data.body(1).xpos[:2].copy()
  return env.data.qpos[:1].copy()


def rollout(gym_id: str, steps: int, seed: int = 0, action_scale: float = 1.0,
            start: tuple[np.ndarray, np.ndarray] | None = None, actions: np.ndarray | None = None,
            stop_on_termination: bool = True) -> Trajectory:
  """Random-action rollout of the unwrapped Gymnasium env (no time limit)."""
  env = make_gym(gym_id)
  obs, _ = env.reset(seed=seed)
  if start is not None:
    env.set_state(*start)
    obs = env._get_obs()
  rng = np.random.default_rng(seed)
  if actions is None:
    actions = action_scale * rng.uniform(-1, 1, size=(steps, env.model.nu))
  rec = {k: [] for k in ("qpos", "qvel", "warmstart", "position", "obs", "rewards", "terminated")}

  def record_state(o):
    rec["qpos"].append(env.data.qpos.copy())
    rec["qvel"].append(env.data.qvel.copy())
    rec["warmstart"].append(env.data.qacc_warmstart.copy())
    rec["position"].append(_position(env, gym_id))
    rec["obs"].append(np.asarray(o).copy())

  record_state(obs)
  for t in range(len(actions)):
    obs, reward, terminated, _, _ = env.step(actions[t])
    rec["rewards"].append(reward)
    rec["terminated"].append(terminated)
    record_state(obs)
    if terminated and stop_on_termination:
      break
  n = len(rec["rewards"])
  return Trajectory(actions=np.asarray(actions[:n]), **{k: np.asarray(v) for k, v in rec.items()})


def ctc_episode(env_name: str, env_config, act: Callable[[np.ndarray], tuple[np.ndarray, float]],
                seed: int) -> dict[str, float]:
  """One episode of Gymnasium's env run as the CTC-MDP of ``env_config`` (envs/ctc.py's rules):
  per decision, ``act(obs) -> (torques, δ)`` sets ``opt.timestep = δ`` for Gymnasium's
  ``frame_skip`` steps; the reward is Gymnasium's r_ori·δ/δ_ori (its velocities already use the
  real duration, since its ``dt`` reads ``opt.timestep``); the episode ends on Gymnasium's
  ``terminated`` or once physical time reaches H. Returns return, decisions, seconds, mean
  decision time."""
  env = make_gym(GYM_IDS[env_name])
  if env.frame_skip != env_config.frame_skip:
    raise ValueError(f"{env_name}: Gymnasium's frame_skip {env.frame_skip} != ours {env_config.frame_skip}")
  obs, _ = env.reset(seed=seed)
  ret, seconds, decisions = 0.0, 0.0, 0
  while True:
    torques, sim_dt = act(np.asarray(obs, np.float32))
    env.model.opt.timestep = float(sim_dt)
    obs, r_ori, terminated, _, _ = env.step(np.asarray(torques, np.float64))
    ret += float(r_ori) * float(sim_dt) / env_config.sim_dt_ori
    seconds += env_config.frame_skip * float(sim_dt)
    decisions += 1
    if terminated or not np.all(np.isfinite(obs)) or env_config.time_limit_reached(seconds):
      break
  env.close()
  return {"return": ret, "decisions": float(decisions), "seconds": seconds,
          "decision_dt": seconds / decisions}
