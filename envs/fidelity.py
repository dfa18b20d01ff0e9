"""Fidelity of the MJX ports against Gymnasium and between physics profiles: the measurements
tests/envs/test_parity.py and tests/envs/test_physics.py share.

``Batched`` is an env with its jitted, vmapped reset / reset_to / step. The one-decision check
restarts MJX from every state of Gymnasium random-action episodes; the statistics check runs the
same random-policy episodes in two profiles and judges the difference against a nudged exact's
spread. Precision follows jax's x64 flag at call time. Needs gymnasium[mujoco] (the test extra).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from envs import backend as mjx_backend
from envs.reference import GYM_IDS, Trajectory, rollout


class Batched:
  """An env with its jitted, vmapped reset / reset_to / step."""

  def __init__(self, env):
    self.env = env
    self.reset = jax.jit(jax.vmap(env.reset))
    self.reset_to = jax.jit(jax.vmap(env.reset_to))
    self.step = jax.jit(jax.vmap(env.step))


def x64() -> bool:
  return bool(jax.config.jax_enable_x64)


def float_dtype():
  return np.float64 if x64() else np.float32


# Largest |error| allowed per quantity: {precision: (observation, reward)}.
ONE_DECISION_TOL = {True: (1e-9, 1e-9), False: (2e-4, 2e-4)}
ROLLOUT_TOL = {True: (1e-8, 1e-8), False: (5e-3, 5e-3)}
# Ant's observation carries contact forces clipped to [-1, 1] and qvel up to ~10; float32 MJX runs
# its 100 Newton iterations to float32 round-off, which is ~1e-6 relative on forces of ~1e2 N.
F32_ANT_FACTOR = 5.0


def episodes(gym_id: str, states: int, action_scale: float = 1.0) -> list[Trajectory]:
  """Random-action episodes (ended at Gymnasium's termination) until ``states`` decisions."""
  trajs, total, seed = [], 0, 0
  while total < states:
    traj = rollout(gym_id, steps=states - total, seed=seed, action_scale=action_scale)
    trajs.append(traj)
    total += len(traj.rewards)
    seed += 1
  return trajs


def restart(c, qpos, qvel, warmstart, position):
  keys = jax.random.split(jax.random.PRNGKey(0), len(qpos))
  state = c.reset_to(jnp.asarray(qpos, float_dtype()), jnp.asarray(qvel, float_dtype()), keys)
  # The rest of the simulator state a Gymnasium step carries: solver warm start, and (Ant)
  # the torso position the step's velocity is measured from.
  return state.replace(
      data=state.data.replace(qacc_warmstart=jnp.asarray(warmstart, float_dtype())),
      info={"position": jnp.asarray(position, float_dtype())})


def as_actions(actions):
  return jnp.asarray(actions, float_dtype())


def tolerance(table, env_name, x64):
  obs_tol, rew_tol = table[x64]
  if env_name == "ant" and not x64:
    obs_tol, rew_tol = obs_tol * F32_ANT_FACTOR, rew_tol * F32_ANT_FACTOR
  return obs_tol, rew_tol


def one_decision_errors(c, env_name: str, states: int = 120, chunk: int | None = None) -> dict:
  """test_parity (a): one decision restarted from each state of Gymnasium random-action episodes.

  Returns the largest |error| of the observation and the reward, and whether ``terminal``
  agrees everywhere (and no truncation happened), compared exactly as test_parity does.
  ``chunk`` steps the states in batches of that size (the last one padded), so one compiled
  batch shape serves any number of states."""
  trajs = episodes(GYM_IDS[env_name], states=states)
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
    out = c.step(restart(c, *part[:4]), as_actions(part[4]))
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
  return tolerance(ONE_DECISION_TOL, env_name, x64())


def parity_passes(err: dict, env_name: str) -> bool:
  """test_parity's one-decision verdict on a ``one_decision_errors`` result."""
  obs_tol, rew_tol = parity_tolerance(env_name)
  return bool(err["obs_err"] < obs_tol and err["reward_err"] < rew_tol and err["terminal_ok"])


# The short statistics check (tests/envs/test_physics.py, tests/envs/test_backend.py,
# experiments/results/linesearch_fidelity_fast.json): 120 fixed episodes, run 120 at a time (the
# batch shape the parity tests compile, so no extra compilation). Ant's random episodes run up to
# 1000 decisions, so here they are cut at 50 (the statistics of 2.5 s episodes;
# experiments/results/physics_study.json has the long ones).
SHORT_STATS_EPISODES = 120
SHORT_STATS_MAX_DECISIONS = {"ant": 50}
ACTION_NUDGE = 1e-4  # about the float32 one-decision error we accept (test_parity: 2e-4)


def short_random_policy_stats(c, env_name: str, action_nudge: float = 0.0) -> dict:
  """``random_policy_stats`` on the short check's episodes."""
  return random_policy_stats(c, SHORT_STATS_EPISODES, batch=SHORT_STATS_EPISODES,
                             max_decisions=SHORT_STATS_MAX_DECISIONS.get(env_name),
                             action_nudge=action_nudge)


def episodeas_actions(seed: int, episode: int, decisions: int, nu: int) -> np.ndarray:
  """Uniform [-1, 1] actions of one episode: a function of (seed, episode) only, so two profiles
  see the same actions at the same decision of the same episode, however long earlier ones ran."""
  return np.random.default_rng((seed, episode)).uniform(-1.0, 1.0, size=(decisions, nu))


def random_policy_stats(c, episodes: int, seed: int = 0, batch: int = 64,
                        max_decisions: int | None = None, action_nudge: float = 0.0) -> dict:
  """Episode statistics of uniform random actions in ``mdp`` mode, on a fixed set of episodes.

  Episode i starts from ``reset(fold_in(PRNGKey(seed), i))`` and gets ``episodeas_actions(seed, i)``,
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
  nu, dtype = env.action_size, float_dtype()
  key_of = lambda i: jax.random.fold_in(jax.random.PRNGKey(seed), i)
  keys_of = lambda ids: jnp.stack([key_of(int(max(i, 0))) for i in ids])
  acts = {}

  def action(i, t):
    if i not in acts:
      a = episodeas_actions(seed, i, horizon, nu)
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
  return mjx_backend.map_states(pick, new, old)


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
