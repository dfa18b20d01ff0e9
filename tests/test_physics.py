"""Physics profiles: every profile keeps test_parity's one-decision float32 tolerances against
Gymnasium, and ``fast`` keeps random-policy episode statistics close to ``exact``.

The helpers here (``one_decision_errors``, ``random_policy_stats``, ``stats_differences``) are
also what ``experiments/physics_study.py`` measures with, on more episodes.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import ENV_NAMES, GYM_IDS, X64, compiled
from test_parity import ONE_DECISION_TOL, _actions, _episodes, _restart, _tolerance

import envs
from envs import physics

# -- what both the tests and the study measure ---------------------------------------------------


def one_decision_errors(c, env_name: str, states: int = 120, chunk: int | None = None) -> dict:
  """test_parity (a): one decision restarted from each state of Gymnasium random-action episodes.

  Returns the largest |error| of the observation and the reward, and whether ``terminal``
  agrees everywhere (and no truncation happened), compared exactly as test_parity does.
  ``chunk`` steps the states in batches of that size (the last one padded), so one compiled
  batch shape serves any number of states."""
  trajs = _episodes(GYM_IDS[env_name], states=states)
  cat = lambda f: np.concatenate([f(t) for t in trajs])
  inputs = [cat(lambda t: t.qpos[:-1]), cat(lambda t: t.qvel[:-1]),
            cat(lambda t: t.warmstart[:-1]), cat(lambda t: t.position[:-1]),
            cat(lambda t: t.actions)]
  n = len(inputs[0])
  size = n if chunk is None else chunk
  obs, reward, terminal, truncation = [], [], [], []
  for lo in range(0, n, size):
    part = [x[lo:lo + size] for x in inputs]
    pad = size - len(part[0])
    part = [np.concatenate([x, np.repeat(x[-1:], pad, axis=0)]) for x in part]
    out = c.step(_restart(c, *part[:4]), _actions(part[4]))
    keep = size - pad
    obs.append(np.asarray(out.final_obs)[:keep]), reward.append(np.asarray(out.reward)[:keep])
    terminal.append(np.asarray(out.terminal)[:keep])
    truncation.append(np.asarray(out.truncation)[:keep])
  obs, reward, terminal, truncation = map(np.concatenate, (obs, reward, terminal, truncation))
  terminal_ok = (np.array_equal(terminal, cat(lambda t: t.terminated))
                 and not truncation.any())
  return {"obs_err": float(np.abs(obs - cat(lambda t: t.obs[1:])).max()),
          "reward_err": float(np.abs(reward - cat(lambda t: t.rewards)).max()),
          "terminal_ok": bool(terminal_ok), "states": int(n)}


def parity_tolerance(env_name: str) -> tuple[float, float]:
  """(observation, reward) tolerance of test_parity's one-decision test in this precision."""
  return _tolerance(ONE_DECISION_TOL, env_name, X64)


def episode_actions(seed: int, episode: int, decisions: int, nu: int) -> np.ndarray:
  """Uniform [-1, 1] actions of one episode: a function of (seed, episode) only, so two profiles
  see the same actions at the same decision of the same episode, however long earlier ones ran."""
  return np.random.default_rng((seed, episode)).uniform(-1.0, 1.0, size=(decisions, nu))


def random_policy_stats(c, episodes: int, seed: int = 0, batch: int = 64,
                        max_decisions: int | None = None, action_nudge: float = 0.0) -> dict:
  """Episode statistics of uniform random actions in ``mdp`` mode, on a fixed set of episodes.

  Episode i starts from ``reset(fold_in(PRNGKey(seed), i))`` and gets ``episode_actions(seed, i)``,
  whichever of the ``batch`` slots runs it (a slot takes the next episode as soon as its own ends),
  so two profiles run the same episodes. An episode ends terminal or truncated at H; with
  ``max_decisions`` one still running then counts as truncated there, with the return it had
  (the statistics of episodes of ``max_decisions`` nominal decisions). ``action_nudge`` adds
  ±that much (random signs, fixed per episode) to every action: the same episodes perturbed by
  about the one-decision error we accept, whose statistics show how far that moves them."""
  env = c.env
  assert not env.config.learns_dt, "random_policy_stats runs mdp-mode environments"
  horizon = env.config.nominal_decisions + 1
  if max_decisions is not None:
    horizon = min(horizon, max_decisions)
  nu, dtype = env.action_size, (np.float64 if X64 else np.float32)
  key_of = lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i)
  keys_of = lambda ids: jnp.stack([key_of(int(max(i, 0))) for i in ids])
  acts = {}

  def action(i, t):
    if i not in acts:
      a = episode_actions(seed, i, horizon, nu)
      if action_nudge:
        signs = np.random.default_rng((seed, i, 1)).choice([-1.0, 1.0], size=a.shape)
        a = np.clip(a + action_nudge * signs, -1.0, 1.0)
      acts[i] = a.astype(dtype)
    return acts[i][t]

  returns, lengths = np.zeros(episodes), np.zeros(episodes, int)
  terminal = np.zeros(episodes, bool)
  blowups = 0
  slot_ep = np.arange(batch)
  slot_ep[slot_ep >= episodes] = -1
  slot_t = np.zeros(batch, int)
  next_ep = int(min(batch, episodes))
  state = c.reset(keys_of(slot_ep))
  while (slot_ep >= 0).any():
    active = slot_ep >= 0
    a = np.stack([action(int(i), int(t)) if i >= 0 else np.zeros(nu, dtype)
                  for i, t in zip(slot_ep, slot_t)])
    state = c.step(state, a)
    slot_t += active
    env_end = (np.asarray(state.terminal) | np.asarray(state.truncation)) & active
    cut = active & ~env_end & (slot_t >= horizon)
    blowups += int((np.asarray(state.nonfinite) & active).sum())
    if not (env_end | cut).any():
      continue
    last_ret, run_ret = np.asarray(state.last_episode.ret), np.asarray(state.episode.ret)
    last_len, term = np.asarray(state.last_episode.decisions), np.asarray(state.terminal)
    for s in np.nonzero(env_end | cut)[0]:
      i = slot_ep[s]
      returns[i] = last_ret[s] if env_end[s] else run_ret[s]
      lengths[i] = last_len[s] if env_end[s] else slot_t[s]
      terminal[i] = bool(term[s]) and env_end[s]
      slot_ep[s], slot_t[s] = (next_ep, 0) if next_ep < episodes else (-1, 0)
      next_ep += int(next_ep < episodes)
      acts.pop(int(i), None)
    fresh_slots = (env_end | cut) & (slot_ep >= 0)
    if fresh_slots.any():
      state = _merge(jnp.asarray(fresh_slots), c.reset(keys_of(slot_ep)), state)
  return {"episodes": int(episodes), "mean_return": float(returns.mean()),
          "std_return": float(returns.std()), "mean_length": float(lengths.mean()),
          "termination_rate": float(terminal.mean()), "blowups": int(blowups),
          "returns": returns.tolist(), "lengths": lengths.tolist(),
          "terminal": terminal.astype(int).tolist()}


def _merge_impl(mask, new, old):
  pick = lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)), x, y)
  return jax.tree.map(pick, new, old)


def _merge(mask, new, old):
  global _MERGE
  if _MERGE is None:
    _MERGE = jax.jit(_merge_impl)
  return _MERGE(mask, new, old)


_MERGE = None


STATS_REL_TOL = 0.02  # mean return and mean length: |fast - exact| <= 2 % of |exact|
STATS_TERM_TOL = 0.02  # termination rate: |fast - exact| <= 2 percentage points


def stats_differences(fast: dict, exact: dict) -> dict:
  """Relative differences of mean return and mean length, absolute difference of termination rate,
  and the paired view (same episodes): share of episodes with the same length, and the standard
  error of each difference over the episode pairs (relative to exact's mean, or in points), which
  says how finely the episode count resolves a difference at all."""
  rel = lambda k: abs(fast[k] - exact[k]) / max(abs(exact[k]), 1e-12)
  pair = lambda k: np.asarray(fast[k], float) - np.asarray(exact[k], float)
  se = lambda k: float(pair(k).std(ddof=1) / np.sqrt(len(pair(k)))) if len(pair(k)) > 1 else 0.0
  same = np.mean(np.asarray(fast["lengths"]) == np.asarray(exact["lengths"]))
  diff = {"return_rel": rel("mean_return"), "length_rel": rel("mean_length"),
          "termination_abs": abs(fast["termination_rate"] - exact["termination_rate"]),
          "same_length_share": float(same),
          "return_rel_se": se("returns") / max(abs(exact["mean_return"]), 1e-12),
          "length_rel_se": se("lengths") / max(abs(exact["mean_length"]), 1e-12),
          "termination_se": se("terminal")}
  diff["passes"] = bool(diff["return_rel"] <= STATS_REL_TOL and diff["length_rel"] <= STATS_REL_TOL
                        and diff["termination_abs"] <= STATS_TERM_TOL
                        and fast["blowups"] == 0)
  return diff


SPREAD_Z = 2.0


def spread_check(fast: dict, exact: dict, nudged: dict) -> dict:
  """Is ``fast`` no farther from ``exact`` than a nudged exact is? Per episode (same resets and
  actions in all three), d_fast = fast − exact and d_nudge = nudged − exact of the return, the
  length and the termination flag. The spread a nudge causes is s = max(|mean d_nudge|,
  z·SE(d_nudge)); each statistic passes if |mean d_fast| ≤ s + z·SE(d_fast), z = 2. A fixed
  relative tolerance is ill-posed where the perturbation alone moves the statistics by more than
  it (Ant, whose episodes are chaotic); a non-chaotic env (Hopper) gets a tight tolerance."""
  se = lambda d: float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else 0.0
  out = {}
  for key in ("returns", "lengths", "terminal"):
    base = np.asarray(exact[key], float)
    d_fast, d_nudge = np.asarray(fast[key], float) - base, np.asarray(nudged[key], float) - base
    spread = max(abs(float(d_nudge.mean())), SPREAD_Z * se(d_nudge))
    bound = spread + SPREAD_Z * se(d_fast)
    out[key] = {"fast_minus_exact": float(d_fast.mean()), "nudged_minus_exact": float(d_nudge.mean()),
                "bound": bound, "passes": bool(abs(float(d_fast.mean())) <= bound)}
  out["passes"] = bool(all(out[k]["passes"] for k in ("returns", "lengths", "terminal"))
                       and fast["blowups"] == 0 and nudged["blowups"] == 0)
  return out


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


# Small-batch version of the study's statistics check: 120 fixed episodes per env, run 120 at a
# time (the batch shape the parity tests compiled, so no extra compilation). Ant's random
# episodes run up to 1000 decisions, so here they are cut at 100 (the statistics of 5 s episodes).
STATS_EPISODES = 120
STATS_MAX_DECISIONS = {"ant": 100}


ACTION_NUDGE = 1e-4  # about the float32 one-decision error we accept (test_parity: 2e-4)


@pytest.mark.skipif(X64, reason="the statistics check runs in float32")
def test_fast_keeps_random_policy_statistics_within_the_exact_spread(env_name):
  """Random-policy episode statistics of fast differ from exact's by no more than exact's own
  differ from a nudged exact's (spread_check), on the same 120 episodes."""
  cap = STATS_MAX_DECISIONS.get(env_name)
  run = lambda c, nudge=0.0: random_policy_stats(c, STATS_EPISODES, batch=STATS_EPISODES,
                                                 max_decisions=cap, action_nudge=nudge)
  exact_c = compiled(env_name, "mdp")
  exact, nudged = run(exact_c), run(exact_c, ACTION_NUDGE)
  fast = run(compiled(env_name, "mdp", physics="fast"))
  check = spread_check(fast, exact, nudged)
  summary = " ".join(f"{k}: fast−exact {v['fast_minus_exact']:+.4g}, nudged−exact "
                     f"{v['nudged_minus_exact']:+.4g}, bound {v['bound']:.3g};"
                     for k, v in check.items() if k != "passes")
  print(f"{env_name}: {summary}")
  assert exact["blowups"] == 0 and fast["blowups"] == 0 and nudged["blowups"] == 0, summary
  assert check["passes"], summary
  # the nudge is a real perturbation: some episodes change (else the test could not fail)
  assert nudged["lengths"] != exact["lengths"] or nudged["returns"] != exact["returns"], summary
