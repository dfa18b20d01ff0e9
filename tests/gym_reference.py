"""Trajectories of Gymnasium's own (C MuJoCo) environments, the reference for the parity tests."""

from __future__ import annotations

import dataclasses

import numpy as np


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
