"""The MJX backend option: MJX's own JAX code (the default) or MuJoCo Warp's kernels (optional).

The first tests run everywhere (CI has no warp-lang): bad settings fail with a plain message before
anything compiles. The rest need warp-lang (``pip install -e ".[warp]"``) and are skipped without
it: warp's one-decision parity against Gymnasium in float32 (the same measurement and tolerance as
test_physics; Ant's needs envs/warp_contact.py), per-element δ under ``vmap`` against the JAX backend, and the guard that turns an
overflowed contact list into a counted blow-up reset.
"""

from __future__ import annotations

import importlib.util

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import X64, compiled
import envs
from envs.fidelity import one_decision_errors, parity_tolerance

HAS_WARP = importlib.util.find_spec("warp") is not None
needs_warp = pytest.mark.skipif(not HAS_WARP or X64, reason="needs warp-lang (float32 only)")


def test_unknown_backend_and_bad_sizes_raise():
  with pytest.raises(ValueError, match="unknown backend 'tpu'; expected one of jax, warp"):
    envs.make("hopper", backend="tpu")
  with pytest.raises(ValueError, match="max_worlds must be a positive integer"):
    envs.make("hopper", backend="jax", max_worlds=0)


def test_warp_refuses_vmapped_seeds_before_compiling(capsys):
  from ctc_jax import cli as train
  assert train.main(["--env", "hopper", "--backend", "warp", "--num-seeds", "3"]) == 2
  assert "backend 'warp' trains one seed per run" in capsys.readouterr().err


@pytest.mark.skipif(HAS_WARP, reason="warp-lang is installed")
def test_warp_without_warp_lang_says_how_to_install(capsys):
  with pytest.raises(ValueError, match=r"pip install -e '\.\[warp\]'"):
    envs.make("hopper", backend="warp")
  from ctc_jax import cli as train
  assert train.main(["--env", "walker2d", "--backend", "warp"]) == 2
  assert "needs the optional warp-lang" in capsys.readouterr().err


@needs_warp
@pytest.mark.parametrize("env_name", ["hopper", "walker2d", "ant"])
@pytest.mark.parametrize("profile", ["exact", "fast"])
def test_warp_one_decision_parity(env_name, profile):
  """Ant holds only with C MuJoCo's plane-capsule frame (envs/warp_contact.py): without it, its
  qpos/qvel leave Gymnasium by 0.86 and its clipped contact forces by 2.0."""
  from envs import warp_contact
  c = compiled(env_name, "mdp", physics=profile, backend="warp")
  assert warp_contact.is_installed()
  err = one_decision_errors(c, env_name)
  obs_tol, rew_tol = parity_tolerance(env_name)
  assert err["terminal_ok"], err
  assert err["obs_err"] <= obs_tol and err["reward_err"] <= rew_tol, err


@needs_warp
def test_warp_per_element_timestep_matches_jax():
  """Eight elements, each with its own δ, for a few decisions: warp's states follow jax's."""
  warp, ref = compiled("walker2d", "ctc", backend="warp"), compiled("walker2d", "ctc")
  keys = jax.random.split(jax.random.PRNGKey(3), 8)
  a, b = warp.reset(keys), ref.reset(keys)
  rng = np.random.default_rng(0)
  for _ in range(3):
    action = rng.uniform(-1, 1, (8, warp.env.action_size)).astype(np.float32)
    action[:, -1] = np.linspace(-1, 1, 8)  # δ from δ_min to δ_max across the batch
    a, b = warp.step(a, jnp.asarray(action)), ref.step(b, jnp.asarray(action))
  assert len(set(np.asarray(a.sim_dt).round(8))) == 8
  np.testing.assert_allclose(np.asarray(a.sim_dt), np.asarray(b.sim_dt), rtol=1e-6)
  np.testing.assert_allclose(np.asarray(a.obs), np.asarray(b.obs), atol=1e-3)
  assert not np.asarray(a.nonfinite).any()


@needs_warp
def test_warp_fast_steps_print_no_iteration_cap_lines(capfd):
  """``fast`` caps the solver by design: MuJoCo Warp's per-world "iterations limit reached" lines
  (one per world and step, from the device) are switched off; real overflows still print."""
  c = compiled("ant", "mdp", physics="fast", backend="warp")
  state = c.reset(jax.random.split(jax.random.PRNGKey(0), 8))
  rng = np.random.default_rng(0)
  for _ in range(10):
    state = c.step(state, jnp.asarray(rng.uniform(-1, 1, (8, c.env.action_size)), jnp.float32))
  jax.block_until_ready(state)
  assert "limit reached" not in capfd.readouterr().out
  assert not np.asarray(state.nonfinite).any()


@needs_warp
def test_warp_contact_overflow_is_a_counted_reset():
  """A batch larger than max_worlds overflows the shared contact list: never a silent step."""
  c = compiled("hopper", "mdp", backend="warp", max_worlds=1)
  state = c.reset(jax.random.split(jax.random.PRNGKey(0), 16))
  state = c.step(state, jnp.zeros((16, c.env.action_size)))
  assert np.asarray(state.nonfinite).all() and int(np.asarray(state.blowups).sum()) == 16


@needs_warp
@pytest.mark.parametrize("env_name", ["hopper", "walker2d", "ant"])
def test_warp_keeps_random_policy_statistics_within_the_exact_spread(env_name):
  """test_physics's statistical check with warp in the place of fast: random-policy episode
  statistics of warp exact against jax exact, judged by jax exact's own spread under a nudge."""
  from envs.fidelity import (ACTION_NUDGE, SHORT_STATS_EPISODES, short_random_policy_stats,
                             spread_check)
  run = lambda c, nudge=0.0: short_random_policy_stats(c, env_name, nudge)
  exact_c = compiled(env_name, "mdp")
  exact, nudged = run(exact_c), run(exact_c, ACTION_NUDGE)
  warp = run(compiled(env_name, "mdp", backend="warp", max_worlds=SHORT_STATS_EPISODES))
  check = spread_check(warp, exact, nudged)
  summary = " ".join(f"{k}: warp−exact {v['fast_minus_exact']:+.4g}, nudged−exact "
                     f"{v['nudged_minus_exact']:+.4g}, bound {v['bound']:.3g};"
                     for k, v in check.items() if k != "passes")
  print(f"{env_name}: {summary}")
  assert warp["blowups"] == 0, summary
  assert check["passes"], summary
