"""Behaviour of the CTC environments: per-element time, reward scaling, episodes by physical
duration, auto-reset, the blow-up guard and configuration errors (CPU, batches of 4)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from conftest import FLOAT, compiled

B = 4
TIME_ACTIONS = np.array([-1.0, -0.5, 0.5, 1.0])  # one time action per batch element


def _keys(n=B, seed=0):
  return jax.random.split(jax.random.PRNGKey(seed), n)


def _actions(c, torque=0.0, time=TIME_ACTIONS):
  nu = c.env.task.action_size
  return jnp.asarray(np.concatenate([np.full((len(time), nu), torque), time[:, None]], 1), FLOAT)


def _short_hopper():
  """Hopper in ctc mode with H = 0.1 s, so truncation comes after a few decisions."""
  return compiled("hopper", "ctc", episode_seconds=0.1)


def _expected_sim_dt(cfg, u):
  return np.asarray(cfg.sim_dt_from_action(jnp.asarray(u)))  # the map itself: tests/envs/test_time_map.py


def test_each_element_advances_its_own_physical_time(env_name):
  c = compiled(env_name, "ctc")
  cfg = c.env.config
  state = c.reset(_keys())
  expected = cfg.frame_skip * _expected_sim_dt(cfg, TIME_ACTIONS)
  for decision in range(1, 3):
    state = c.step(state, _actions(c))
    np.testing.assert_allclose(np.asarray(state.data.time), decision * expected, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(state.decision_dt), expected, rtol=1e-6)
    np.testing.assert_allclose(np.asarray(state.episode.seconds), decision * expected, rtol=1e-5)
  assert len(set(np.asarray(state.data.time).round(7))) == B


def test_batched_element_matches_a_single_env_run_at_its_own_timestep():
  """Element i of the batch (its own δ) gives what element i gives alone: a batch of B copies of
  it returns its result in every slot, whatever the other elements' δ were (the same compiled
  step, so no compile of an unbatched one)."""
  c = _short_hopper()
  state = c.reset(_keys())
  actions = _actions(c, torque=0.3)
  batched = c.step(state, actions)
  for i in range(B):
    copies = c.step(jax.tree.map(lambda x: jnp.repeat(x[i:i + 1], B, axis=0), state),
                    jnp.repeat(actions[i:i + 1], B, axis=0))
    for got in range(B):
      np.testing.assert_allclose(np.asarray(copies.data.qpos[got]), np.asarray(batched.data.qpos[i]), atol=1e-6)
      np.testing.assert_allclose(np.asarray(copies.obs[got]), np.asarray(batched.obs[i]), atol=1e-6)
      np.testing.assert_allclose(float(copies.reward[got]), float(batched.reward[i]), atol=1e-6)
    assert float(copies.sim_dt[0]) == float(batched.sim_dt[i])
  assert len(set(np.asarray(batched.sim_dt).round(7))) == B  # the elements really differ in δ


def test_reward_is_gymnasium_reward_scaled_by_timestep_over_nominal():
  c = _short_hopper()
  cfg, task = c.env.config, c.env.task
  state = c.reset(_keys())
  torque = 0.5
  out = c.step(state, _actions(c, torque=torque))
  sim_dt = _expected_sim_dt(cfg, TIME_ACTIONS)
  # Hopper-v5: forward velocity over the decision's real duration + healthy - ctrl cost.
  velocity = (np.asarray(out.data.qpos[:, 0]) - np.asarray(state.data.qpos[:, 0])) / (cfg.frame_skip * sim_dt)
  r_ori = velocity + task.healthy_reward - task.ctrl_cost_weight * task.action_size * torque**2
  np.testing.assert_allclose(np.asarray(out.reward), r_ori * sim_dt / cfg.sim_dt_ori, rtol=1e-4)
  # The smallest timestep earns about a tenth of the largest for the same dynamics.
  assert out.reward[0] < 0.2 * out.reward[-1]


def test_episode_is_truncated_when_physical_time_reaches_h_not_terminated():
  c = _short_hopper()
  cfg = c.env.config
  state = c.reset(_keys())
  decision_dt = cfg.frame_skip * _expected_sim_dt(cfg, TIME_ACTIONS)
  needed = np.ceil((cfg.episode_seconds - cfg.time_slack) / decision_dt).astype(int)
  truncated_at = np.full(B, -1)
  for t in range(1, needed.max() + 1):
    state = c.step(state, _actions(c))
    assert not np.asarray(state.terminal).any()
    newly = np.asarray(state.truncation) & (truncated_at < 0)
    truncated_at[newly] = t
  np.testing.assert_array_equal(truncated_at, needed)
  np.testing.assert_allclose(np.asarray(state.last_episode.seconds), needed * decision_dt, rtol=1e-5)
  np.testing.assert_array_equal(np.asarray(state.last_episode.decisions), needed)
  np.testing.assert_allclose(np.asarray(state.last_episode.mean_decision_dt), decision_dt, rtol=1e-5)


def test_unhealthy_state_terminates_and_auto_resets_with_final_observation_kept():
  c = _short_hopper()
  fresh = c.reset(_keys())
  qpos = np.asarray(fresh.data.qpos).copy()
  qpos[:2, 1] = 0.5  # torso below Hopper's healthy z range (0.7, inf) for elements 0 and 1
  state = c.reset_to(jnp.asarray(qpos), fresh.data.qvel, _keys(seed=1))
  out = c.step(state, _actions(c))
  np.testing.assert_array_equal(np.asarray(out.terminal), [True, True, False, False])
  assert not np.asarray(out.truncation).any()
  # Reset elements start a new episode; the decision's own outcome stays in final_obs.
  np.testing.assert_array_equal(np.asarray(out.data.time[:2]), 0.0)
  assert (np.asarray(out.data.qpos[:2, 1]) > 1.2).all()
  assert np.abs(np.asarray(out.final_obs[:2, 0]) - np.asarray(out.obs[:2, 0])).min() > 0.5
  np.testing.assert_array_equal(np.asarray(out.final_obs[2:]), np.asarray(out.obs[2:]))
  np.testing.assert_array_equal(np.asarray(out.episode.decisions), [0, 0, 1, 1])
  np.testing.assert_array_equal(np.asarray(out.last_episode.decisions), [1, 1, 0, 0])
  np.testing.assert_array_equal(np.asarray(out.episodes_done), [1, 1, 0, 0])
  # New episodes get different reset noise.
  assert not np.allclose(np.asarray(out.obs[0]), np.asarray(out.obs[1]))


def test_blow_up_is_terminal_reset_and_counted_and_no_nan_leaves():
  c = _short_hopper()
  fresh = c.reset(_keys())
  qvel = np.asarray(fresh.data.qvel).copy()
  qvel[0] = 1e30  # integrating this overflows to inf/NaN within a decision
  state = c.reset_to(fresh.data.qpos, jnp.asarray(qvel), _keys(seed=2))
  out = c.step(state, _actions(c))
  np.testing.assert_array_equal(np.asarray(out.nonfinite), [True, False, False, False])
  np.testing.assert_array_equal(np.asarray(out.blowups), [1, 0, 0, 0])
  assert bool(out.terminal[0]) and not bool(out.truncation[0])
  assert float(out.reward[0]) == 0.0
  for leaf in jax.tree.leaves((out.obs, out.final_obs, out.reward, out.data.qpos, out.data.qvel,
                               out.episode, out.last_episode)):
    assert np.isfinite(np.asarray(leaf)).all()
  again = c.step(out, _actions(c))
  assert np.isfinite(np.asarray(again.obs)).all() and not bool(again.nonfinite[0])


def test_mdp_mode_has_no_time_action_and_uses_nominal_timestep():
  env = envs.make("hopper", mode="mdp")
  assert env.action_size == env.task.action_size == 3
  assert envs.make("hopper", mode="ctc").action_size == 4
  assert float(env.sim_dt(jnp.zeros(3))) == pytest.approx(0.002)


def test_the_envs_provide_what_the_learner_needs():
  from ctc_jax.env_api import LearnerEnv, TimeConfig
  from envs.probe import TrackingProbe
  for env in (envs.make("hopper", mode="constrained"), envs.make("ant", mode="mdp"), TrackingProbe()):
    assert isinstance(env, LearnerEnv) and isinstance(env.config, TimeConfig), env.name
  state = envs.make("hopper").reset(jax.random.PRNGKey(0))
  for field in ("obs", "final_obs", "reward", "terminal", "nonfinite", "done", "decision_dt",
                "blowups"):
    assert hasattr(state, field), field
  for field in ("ret", "decisions", "seconds", "mean_decision_dt"):
    assert hasattr(state.last_episode, field), field


def test_table_3_defaults():
  h, w, a = (envs.default_config(n) for n in ("hopper", "walker2d", "ant"))
  assert (h.episode_seconds, h.sim_dt_ori, h.sim_dt_min, h.sim_dt_max, h.frame_skip,
          h.target_decision_dt) == (8.0, 0.002, 0.00064, 0.0064, 4, 0.008)
  assert w == h
  assert (a.episode_seconds, a.sim_dt_ori, a.sim_dt_min, a.sim_dt_max, a.frame_skip,
          a.target_decision_dt) == (50.0, 0.01, 0.002, 0.02, 5, 0.05)
  assert h.nominal_decisions == a.nominal_decisions == 1000


@pytest.mark.parametrize("kwargs, message", [
    (dict(name="humanoid"), "unknown environment 'humanoid'; known: hopper, walker2d, ant"),
    (dict(name="hopper", mode="semi"), "unknown mode 'semi'"),
    (dict(name="hopper", sim_dt_min=0.004, sim_dt_max=0.001), "timestep bounds are reversed"),
    (dict(name="hopper", sim_dt_min=0.0), "sim_dt_min must be a positive number"),
    (dict(name="hopper", sim_dt_max=-1.0), "sim_dt_max must be a positive number"),
    (dict(name="ant", target_decision_dt=0.2), "target_decision_dt=0.2 s cannot be reached"),
    (dict(name="hopper", target_decision_dt=0.001), "cannot be reached"),
    (dict(name="hopper", episode_seconds=0), "episode_seconds must be a positive number"),
    (dict(name="hopper", frame_skip=0), "frame_skip must be a positive integer"),
    (dict(name="hopper", timestep=0.1), "unknown option(s) timestep"),
    (dict(name="hopper", physics="turbo"), "unknown physics profile 'turbo'"),
])
def test_bad_configuration_is_refused_with_a_clear_message(kwargs, message, monkeypatch):
  # Nothing may be built (let alone compiled) before the error.
  monkeypatch.setattr(envs.CTCEnv, "__init__", lambda *a, **k: pytest.fail("env was built"))
  with pytest.raises(ValueError, match=_literal(message)):
    envs.make(**kwargs)


def _literal(text):
  import re
  return re.escape(text)


def test_importing_envs_prints_nothing_without_warp():
  import importlib.util
  import subprocess
  import sys
  if importlib.util.find_spec("warp") is not None:
    pytest.skip("warp-lang is installed")
  out = subprocess.run([sys.executable, "-c", "import envs, ctc_jax"], capture_output=True, text=True,
                       timeout=120, cwd=str(__import__("pathlib").Path(__file__).resolve().parents[2]))
  assert out.returncode == 0, out.stderr[-2000:]
  assert out.stdout == ""


def test_a_decision_budget_sets_delta_and_the_episode_bound_follows_the_shortest_decision():
  cfg = envs.make_config("hopper", decisions_per_episode=500)
  assert cfg.target_decision_dt == pytest.approx(8.0 / 500)
  assert envs.make_config("hopper", decisions_per_episode=500, episode_seconds=4.0).target_decision_dt \
      == pytest.approx(4.0 / 500)
  with pytest.raises(ValueError, match="not both"):
    envs.make_config("hopper", decisions_per_episode=500, target_decision_dt=0.01)
  with pytest.raises(ValueError, match="must be > 0"):
    envs.make_config("hopper", decisions_per_episode=0)
  # H / (n·δ_min) with a time action; H / (n·δ_ori) without one
  assert envs.make_config("hopper").max_decisions == math.ceil(8.0 / (4 * 0.00064)) + 1
  assert envs.make_config("hopper", mode="mdp").max_decisions == 1000 + 1
