"""Parity of the MJX ports with Gymnasium's own environments at δ = δ_ori (``mdp`` mode).

(a) one decision restarted from every state of Gymnasium trajectories (no chaos can build up);
(b) rollouts from the same (qpos, qvel) with the same random actions, capped where the CPU
    simulator disagrees with itself after a 1e-10 nudge of its start.
Both in float64 (agreement to ~1e-9) and float32 (looser, stated tolerances).
"""

from __future__ import annotations


import numpy as np

from conftest import GYM_IDS, X64, compiled
from envs.fidelity import (ONE_DECISION_TOL, ROLLOUT_TOL, as_actions, episodes, restart,
                           tolerance)
from envs.reference import rollout

def test_one_decision_from_each_gymnasium_state_matches(env_name):
  c, x64 = compiled(env_name, "mdp"), X64
  trajs = episodes(GYM_IDS[env_name], states=120)
  cat = lambda f: np.concatenate([f(t) for t in trajs])
  state = restart(c, cat(lambda t: t.qpos[:-1]), cat(lambda t: t.qvel[:-1]),
                   cat(lambda t: t.warmstart[:-1]), cat(lambda t: t.position[:-1]))
  out = c.step(state, as_actions(cat(lambda t: t.actions)))

  obs_tol, rew_tol = tolerance(ONE_DECISION_TOL, env_name, x64)
  obs_err = np.abs(np.asarray(out.final_obs) - cat(lambda t: t.obs[1:])).max()
  rew_err = np.abs(np.asarray(out.reward) - cat(lambda t: t.rewards)).max()
  assert obs_err < obs_tol, f"observation differs by {obs_err:.3g}"
  assert rew_err < rew_tol, f"reward differs by {rew_err:.3g}"
  np.testing.assert_array_equal(np.asarray(out.terminal), cat(lambda t: t.terminated))
  assert not np.asarray(out.truncation).any()


# Rollouts stop where the CPU simulator disagrees with itself: after a 1e-10 nudge of the start
# qpos its observation moves by > 1e-3. Float32 round-off acts like a fresh ~1e-7 nudge in every
# frame; a single 1e-7 nudge already moves Gymnasium's Ant by > 1e-3 at decision 43, so float32
# Ant is compared over its first 30 decisions (Hopper and Walker2d are not chaotic here).
F32_ROLLOUT_CAP = {"ant": 30}


def _self_consistent_horizon(gym_id, start, actions, limit, nudge=1e-10, tol=1e-3):
  """Decisions for which Gymnasium agrees with itself (obs within ``tol``) after ``nudge``."""
  base = rollout(gym_id, len(actions), start=start, actions=actions)
  nudged = rollout(gym_id, len(actions), start=(start[0] + nudge, start[1]), actions=actions)
  n = min(len(base.rewards), len(nudged.rewards))
  err = np.abs(base.obs[1:n + 1] - nudged.obs[1:n + 1]).max(axis=1)
  bad = np.nonzero(err > tol)[0]
  return min(limit, n, bad[0] if len(bad) else n), base


# (seed, action scale) of the rollouts: small random torques keep Hopper and Walker up for long
# enough (Walker still falls, at decision 93, so termination is compared too).
ROLLOUT_SETTINGS = {"hopper": (0, 0.1), "walker2d": (0, 0.1), "ant": (0, 0.1)}


def test_rollout_from_same_start_and_actions_matches(env_name):
  x64 = X64
  gym_id = GYM_IDS[env_name]
  seed, scale = ROLLOUT_SETTINGS[env_name]
  first = rollout(gym_id, steps=0, seed=seed)
  start = (first.qpos[0], first.qvel[0])
  actions = scale * np.random.default_rng(seed).uniform(-1, 1, size=(200, first.actions.shape[1]))
  horizon, ref = _self_consistent_horizon(gym_id, start, actions, limit=200)
  assert horizon >= 50, f"Gymnasium itself is chaotic after {horizon} decisions"
  if not x64:
    horizon = min(horizon, F32_ROLLOUT_CAP.get(env_name, horizon))

  c = compiled(env_name, "mdp")
  state = restart(c, start[0][None], start[1][None], ref.warmstart[:1], ref.position[:1])
  step = lambda s, a: (c.step(s, a[None]),) * 2
  obs, rewards, terminal = [], [], []
  for t in range(horizon):
    state, _ = step(state, as_actions(actions[t]))
    obs.append(np.asarray(state.final_obs[0]))
    rewards.append(float(state.reward[0]))
    terminal.append(bool(state.terminal[0]))

  obs_tol, rew_tol = tolerance(ROLLOUT_TOL, env_name, x64)
  obs_err = np.abs(np.asarray(obs) - ref.obs[1:horizon + 1]).max()
  rew_err = np.abs(np.asarray(rewards) - ref.rewards[:horizon]).max()
  assert obs_err < obs_tol, f"after {horizon} decisions the observation differs by {obs_err:.3g}"
  assert rew_err < rew_tol, f"after {horizon} decisions the reward differs by {rew_err:.3g}"
  np.testing.assert_array_equal(terminal, ref.terminated[:horizon])
