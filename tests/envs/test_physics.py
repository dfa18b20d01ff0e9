"""Physics profiles: every profile keeps test_parity's one-decision float32 tolerances against
Gymnasium, and ``fast`` keeps random-policy episode statistics within exact's own spread. So does
``exact`` under the closed-form line search (envs/mjx_linesearch.py), which is not bitwise MJX's.

The measurements are ``envs/fidelity.py``'s.
"""

from __future__ import annotations

import functools

import pytest

from conftest import ENV_NAMES, X64, compiled
import envs
from envs import physics
from envs.fidelity import (ACTION_NUDGE, one_decision_errors, parity_tolerance,
                           short_random_policy_stats, spread_check)

# -- tests -----------------------------------------------------------------------------------------


def test_unknown_profile_raises():
  with pytest.raises(ValueError, match="unknown physics profile 'turbo' for hopper; known: exact"):
    physics.get("hopper", "turbo")
  with pytest.raises(ValueError, match="unknown physics profile"):
    envs.make("ant", mode="mdp", physics="turbo")


def test_every_env_has_exact_and_fast():
  for name in ENV_NAMES:
    profiles = physics.PROFILES[name]
    assert {"exact", "fast"} <= set(profiles), name
    assert profiles["exact"].options == {} and profiles["exact"].contacts == {}
    for profile in profiles.values():
      assert profile.why.strip(), f"{name}/{profile.name} states no reason"


def test_bad_profile_settings_raise():
  import mujoco
  model = mujoco.MjModel.from_xml_path(envs.base.gymnasium_asset("hopper.xml"))
  with pytest.raises(ValueError, match="no field 'iteratons'"):
    physics.PhysicsProfile("typo", "a typo", options={"iteratons": 4}).apply(model)
  with pytest.raises(ValueError, match="no geom 'tail'"):
    physics.PhysicsProfile("typo", "a typo", contacts={"tail": (0, 0)}).apply(model)


# Contacts MJX allocates per step (two per plane-capsule pair): exact, fast.
CONTACTS = {"hopper": (11, 9), "walker2d": (14, 8), "ant": (25, 25)}


def test_fast_profile_changes_the_device_model(env_name):
  profile = physics.get(env_name, "fast")
  fast, exact = compiled(env_name, "mdp", physics="fast").env, compiled(env_name, "mdp").env
  for key, value in profile.options.items():
    assert getattr(fast.task.mj_model.opt, key) == value
    assert getattr(fast.task.model.opt, key) == value  # what the device model runs with
  for geom, bits in profile.contacts.items():
    gid = fast.task.mj_model.geom(geom).id
    assert (fast.task.mj_model.geom_contype[gid], fast.task.mj_model.geom_conaffinity[gid]) == bits
  ncon = lambda env: env.task.data0._impl.contact.dist.shape[0]
  assert (ncon(exact), ncon(fast)) == CONTACTS[env_name]
  assert exact.task.mj_model.opt.iterations == 100  # the exact env's model is untouched


@pytest.mark.parametrize("profile", ["exact", "fast"])
def test_one_decision_parity(env_name, profile):
  """Same states, actions, comparison and tolerances as test_parity (a)."""
  if X64 and profile != "exact":
    pytest.skip("fast profiles are chosen for float32")
  c = compiled(env_name, "mdp") if profile == "exact" else compiled(env_name, "mdp", physics=profile)
  err = one_decision_errors(c, env_name)
  obs_tol, rew_tol = parity_tolerance(env_name)
  assert err["obs_err"] < obs_tol, f"{profile}: observation differs by {err['obs_err']:.3g}"
  assert err["reward_err"] < rew_tol, f"{profile}: reward differs by {err['reward_err']:.3g}"
  assert err["terminal_ok"], f"{profile}: terminal flags differ from Gymnasium's"


# The statistics check below is the short version of the study's (envs.fidelity: 120 episodes,
# Ant's cut at 50 decisions).


@functools.lru_cache(maxsize=None)
def _exact_and_nudged(env_name):
  """Random-policy statistics of ``exact`` and of ``exact`` under the action nudge (computed once)."""
  exact_c = compiled(env_name, "mdp")
  return (short_random_policy_stats(exact_c, env_name),
          short_random_policy_stats(exact_c, env_name, ACTION_NUDGE))


def _check_within_exact_spread(env_name, other, label):
  exact, nudged = _exact_and_nudged(env_name)
  check = spread_check(other, exact, nudged)
  summary = " ".join(f"{k}: {label}−exact {v['fast_minus_exact']:+.4g}, nudged−exact "
                     f"{v['nudged_minus_exact']:+.4g}, bound {v['bound']:.3g};"
                     for k, v in check.items() if k != "passes")
  print(f"{env_name}: {summary}")
  assert exact["blowups"] == 0 and other["blowups"] == 0 and nudged["blowups"] == 0, summary
  assert check["passes"], summary
  # the nudge is a real perturbation: some episodes change (else the test could not fail)
  assert nudged["lengths"] != exact["lengths"] or nudged["returns"] != exact["returns"], summary


@pytest.mark.skipif(X64, reason="the statistics check runs in float32")
def test_fast_keeps_random_policy_statistics_within_the_exact_spread(env_name):
  """Random-policy episode statistics of fast differ from exact's by no more than exact's own
  differ from a nudged exact's (spread_check), on the same 120 episodes."""
  fast = compiled(env_name, "mdp", physics="fast")
  _check_within_exact_spread(env_name, short_random_policy_stats(fast, env_name),
                             "fast")


@pytest.mark.skipif(X64, reason="the closed-form search is checked in float32")
def test_closed_form_line_search_keeps_parity_and_the_exact_statistics(env_name):
  """``exact`` with the closed-form line search: test_parity's one-decision tolerances against
  Gymnasium, and random-policy statistics within exact's own spread (as fast above)."""
  c = compiled(env_name, "mdp", linesearch="closed_form")
  err = one_decision_errors(c, env_name)
  obs_tol, rew_tol = parity_tolerance(env_name)
  print(f"{env_name}: one decision, observation error {err['obs_err']:.3g}, reward error "
        f"{err['reward_err']:.3g}")
  assert err["obs_err"] < obs_tol, f"observation differs by {err['obs_err']:.3g}"
  assert err["reward_err"] < rew_tol, f"reward differs by {err['reward_err']:.3g}"
  assert err["terminal_ok"], "terminal flags differ from Gymnasium's"
  _check_within_exact_spread(env_name, short_random_policy_stats(c, env_name), "closed_form")
