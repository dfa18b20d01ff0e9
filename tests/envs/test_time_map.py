"""The time action -> physics timestep maps of envs.config (no MJX: pure arithmetic)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs


@pytest.mark.parametrize("name", ["hopper", "walker2d", "ant"])
def test_log_map_hits_the_bounds_and_puts_the_target_at_zero(name):
  cfg = envs.make_config(name, mode="constrained")
  dt = np.asarray(cfg.sim_dt_from_action(jnp.array([-1.0, 0.0, 1.0, -3.0, 3.0])))
  np.testing.assert_allclose(dt, [cfg.sim_dt_min, cfg.target_decision_dt / cfg.frame_skip,
                                  cfg.sim_dt_max, cfg.sim_dt_min, cfg.sim_dt_max], rtol=1e-6)


def test_log_map_takes_equal_ratios_for_equal_steps():
  cfg = envs.make_config("ant", mode="constrained")  # Δ/n = 0.01 between 0.002 and 0.02
  dt = np.asarray(cfg.sim_dt_from_action(jnp.array([-0.5, 0.5])))
  np.testing.assert_allclose(dt, [np.sqrt(0.002 * 0.01), np.sqrt(0.01 * 0.02)], rtol=1e-6)


def test_linear_map_is_the_papers_affine_map():
  cfg = envs.make_config("hopper", mode="ctc", time_map="linear")
  dt = np.asarray(cfg.sim_dt_from_action(jnp.array([-1.0, 0.0, 0.5])))
  np.testing.assert_allclose(dt, [0.00064, 0.00352, 0.00064 + 0.75 * 0.00576], rtol=1e-6)


@pytest.mark.parametrize("time_map", ["log", "linear"])
def test_inverse_map_round_trips(time_map):
  cfg = envs.make_config("ant", mode="ctc", time_map=time_map)
  u = jnp.linspace(-1.0, 1.0, 41)
  np.testing.assert_allclose(cfg.action_from_sim_dt(cfg.sim_dt_from_action(u)), u, atol=2e-6)


@pytest.mark.parametrize("name, time_map, expected", [
    ("hopper", "log", 1.0), ("ant", "log", 1.0),
    ("hopper", "linear", 1.76), ("ant", "linear", 1.10)])   # the paper's map: (δ_min + δ_max)/2
def test_warmup_decisions_average_the_target_under_the_log_map(name, time_map, expected):
  cfg = envs.make_config(name, mode="constrained", time_map=time_map)
  u = cfg.random_time_action(jax.random.PRNGKey(0), (200_000,))
  assert float(jnp.min(u)) >= -1.0 and float(jnp.max(u)) <= 1.0
  ratio = float(jnp.mean(cfg.decision_dt(u[:, None]))) / cfg.target_decision_dt
  assert ratio == pytest.approx(expected, abs=0.01)


def test_a_target_at_a_bound_keeps_the_log_map_finite():
  cfg = envs.make_config("hopper", mode="constrained", target_decision_dt=4 * 0.00064)
  dt = np.asarray(cfg.sim_dt_from_action(jnp.array([-1.0, -0.5, 0.0, 1.0])))
  np.testing.assert_allclose(dt, [0.00064, 0.00064, 0.00064, 0.0064], rtol=1e-6)
  assert np.isfinite(np.asarray(cfg.random_time_action(jax.random.PRNGKey(1), (8,)))).all()


def test_unknown_time_map_is_refused():
  with pytest.raises(ValueError, match="unknown time_map 'cubic'"):
    envs.make_config("hopper", time_map="cubic")
