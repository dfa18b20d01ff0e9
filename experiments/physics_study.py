"""Physics profiles: cost and fidelity of candidate MuJoCo settings per environment.

For each environment and candidate (the registered ``exact`` and ``fast`` profiles plus the
alternatives below), in float32:

  decisions/s   ``jax.jit(jax.vmap(env.step))`` over 64 envs in ``mdp`` mode, uniform random
                actions (auto-resets included), best of a few timed runs after compilation;
  parity        test_parity (a): one decision restarted from ~120 Gymnasium states, largest
                |error| of observation and reward, terminal flags equal; passes under the same
                float32 tolerances (2e-4, x5 for Ant);
  more          the same check on 1024 states (``obs1024``): passes when no error exceeds the
                tolerance or exact's own error on those states (float32 exact Ant exceeds it);
  dt range      one decision at δ_min and δ_max (ctc mode, 512 Gymnasium states) against exact
                in the same mode (``dmin_obs``/``dmax_obs``: largest observation difference);
  statistics    uniform random actions on a fixed set of 256 episodes (episode i: reset key
                fold_in(0, i), actions from rng (0, i)), full episodes (H = 8 s / 50 s):
                mean return, mean length (decisions), termination rate; passes when return and
                length are within 2 % (relative) of ``exact``, termination within 2 points and
                no state blew up. ``sameL``: share of the episodes with the very same length.
                Only for candidates that pass both parity checks.

Columns: ``par``/``more``/``stats`` say ok or FAIL; a profile qualifies as ``fast`` when all three
pass. Timing is on whatever machine runs this (the table's first line names it).

    python experiments/physics_study.py                      # everything, 256 episodes
    python experiments/physics_study.py --envs hopper --candidates exact fast rk4_i4_ls8
    python experiments/physics_study.py --no-stats           # cost and parity only
"""

from __future__ import annotations

import dataclasses
import json
import os
import platform
import time
from typing import Optional

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ.get(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(ROOT, ".jax_cache")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

import numpy as np  # noqa: E402
import tyro  # noqa: E402

import envs  # noqa: E402
from envs import physics  # noqa: E402
from envs.fidelity import (Batched, episodes, one_decision_errors, parity_passes,  # noqa: E402
                           parity_tolerance, random_policy_stats, restart, stats_differences)
from envs.reference import GYM_IDS  # noqa: E402
from ctc_jax.run.pacing import timed  # noqa: E402
from physics_candidates import DEFAULT_CANDIDATES, INTEGRATOR_NAMES, candidate  # noqa: E402

def describe(env) -> str:
  """The settings an env runs with, in words (the MJCF's values where its profile keeps them),
  with the contacts and constraint rows MJX allocates for them."""
  opt, data0 = env.task.mj_model.opt, env.task.data0
  return (f"{INTEGRATOR_NAMES.get(int(opt.integrator), opt.integrator)}, {opt.iterations} it, "
          f"ls {opt.ls_iterations}, tol {opt.tolerance:g}, {data0._impl.contact.dist.shape[0]} contacts, "
          f"{data0._impl.efc_J.shape[0]} rows")


BATCH = 64


class _Timer:
  """decisions/s of c.step over BATCH envs with uniform random actions (auto-resets included)."""

  def __init__(self, c, steps: int):
    self.c, self.steps, self.times = c, steps, []
    self.state = c.reset(jax.random.split(jax.random.PRNGKey(1), BATCH))
    self.actions = jax.random.uniform(jax.random.PRNGKey(2), (steps, BATCH, c.env.action_size),
                                      minval=-1.0, maxval=1.0)
    # the first call includes compilation (or a cache load)
    self.state, self.first_call_s = timed(c.step, self.state, self.actions[0])

  def _decisions(self, state):
    for t in range(self.steps):
      state = self.c.step(state, self.actions[t])
    return state

  def run(self):
    self.state, seconds = timed(self._decisions, self.state)
    self.times.append(seconds)

  @property
  def rate(self) -> float:
    return BATCH * self.steps / min(self.times)

  @property
  def median_rate(self) -> float:
    return BATCH * self.steps / float(np.median(self.times))


def evaluate(env_name, name, profile, args, exact):
  """Compile one candidate and check it; returns (row, timer, stats). ``exact`` holds the exact
  profile's results (None while evaluating exact itself)."""
  physics.PROFILES[env_name].setdefault(name, profile)
  c = Batched(envs.make(env_name, mode="mdp", physics=name))
  t0 = time.perf_counter()
  timer = _Timer(c, args.steps)
  obs_tol, rew_tol = parity_tolerance(env_name)
  par = one_decision_errors(c, env_name, states=120, chunk=BATCH)  # test_parity (a)'s states
  par["passes"] = parity_passes(par, env_name)
  row = {"env": env_name, "profile": name, "settings": describe(c.env),
         "options": {k: (float(v) if isinstance(v, float) else int(v)) for k, v in profile.options.items()},
         "contacts": {g: list(v) for g, v in profile.contacts.items()},
         "first_call_s": timer.first_call_s, "parity": par}
  if args.more_states:
    # The same check on more states, as a margin: no worse than the tolerance or than exact.
    more = one_decision_errors(c, env_name, states=args.more_states, chunk=BATCH)
    ref = more if exact is None else exact["row"]["parity_more"]
    more["passes"] = bool(more["terminal_ok"]
                          and more["obs_err"] <= max(obs_tol, ref["obs_err"])
                          and more["reward_err"] <= max(rew_tol, ref["reward_err"]))
    row["parity_more"] = more
  checked = par["passes"] and row.get("parity_more", {"passes": True})["passes"]
  stats = None
  if args.stats and (checked or exact is None):
    stats = random_policy_stats(c, args.episodes, batch=BATCH)
    row["stats"] = stats  # per-episode returns, lengths and terminal flags included
    row["stats_vs_exact"] = None if exact is None else stats_differences(stats, exact["stats"])
  if args.dt_range and exact is not None and checked:
    row["dt_range_vs_exact"] = dt_range_errors(env_name, name, exact["ctc"])
  row["check_seconds"] = time.perf_counter() - t0
  return row, timer, stats


def dt_range_errors(env_name, name, exact_ctc, states: int = 512) -> dict:
  """One decision at δ_min and at δ_max (``ctc`` mode, time action -1 / +1) from Gymnasium's
  states, against ``exact`` in the same mode: parity covers δ_ori only, training uses the range."""
  c = Batched(envs.make(env_name, mode="ctc", physics=name))
  trajs = episodes(GYM_IDS[env_name], states=states)
  cat = lambda f: np.concatenate([f(t) for t in trajs])
  inputs = [cat(lambda t: t.qpos[:-1]), cat(lambda t: t.qvel[:-1]), cat(lambda t: t.warmstart[:-1]),
            cat(lambda t: t.position[:-1]), cat(lambda t: t.actions)]
  out = {}
  for label, time_action in (("dt_min", -1.0), ("dt_max", 1.0)):
    obs_err = rew_err = 0.0
    term_diff = 0
    for lo in range(0, states, BATCH):
      part = [x[lo:lo + BATCH] for x in inputs]
      keep = len(part[0])
      part = [np.concatenate([x, np.repeat(x[-1:], BATCH - keep, axis=0)]) for x in part]
      act = np.concatenate([part[4], np.full((BATCH, 1), time_action)], axis=1).astype(np.float32)
      res = [k.step(restart(k, *part[:4]), act) for k in (c, exact_ctc)]
      f, e = [jax.tree.map(lambda x: np.asarray(x)[:keep], r) for r in res]
      obs_err = max(obs_err, float(np.abs(f.final_obs - e.final_obs).max()))
      rew_err = max(rew_err, float(np.abs(f.reward - e.reward).max()))
      term_diff += int((f.terminal != e.terminal).sum())
    out[label] = {"obs_err": obs_err, "reward_err": rew_err, "terminal_differs": term_diff,
                  "states": states}
  return out


def _flag(ok) -> str:
  return "-" if ok is None else ("ok" if ok else "FAIL")


def fmt(row) -> str:
  par, more = row["parity"], row.get("parity_more")
  s = (f"{row['env']:8s} {row['profile']:26s} {row['settings']:50s} {row['decisions_per_s']:6.0f} "
       f"{par['obs_err']:8.1e} {par['reward_err']:8.1e} {_flag(par['passes']):4s} "
       f"{(more or {}).get('obs_err', float('nan')):8.1e} {_flag(more and more['passes']):4s}")
  dt = row.get("dt_range_vs_exact")
  s += (f" {dt['dt_min']['obs_err']:8.1e} {dt['dt_max']['obs_err']:8.1e}" if dt else f" {'-':>8s} {'-':>8s}")
  if "stats" in row:
    st, d = row["stats"], row["stats_vs_exact"]
    s += f" {st['mean_return']:8.3f} {st['mean_length']:7.2f} {st['termination_rate']:5.3f}"
    if d is not None:
      s += (f" {100 * d['return_rel']:5.2f}% {100 * d['length_rel']:5.2f}% "
            f"{100 * d['termination_abs']:4.2f}pt {100 * d['same_length_share']:5.1f}% "
            f"{_flag(d['passes'])}  (SE {100 * d['return_rel_se']:.1f}% "
            f"{100 * d['length_rel_se']:.1f}% {100 * d['termination_se']:.1f}pt)")
  return s


HEADER = (f"{'env':8s} {'profile':26s} {'settings':50s} {'dec/s':>6s} {'obs_err':>8s} "
          f"{'rew_err':>8s} par  {'obs1024':>8s} more {'dmin_obs':>8s} {'dmax_obs':>8s} "
          f"{'return':>8s} {'length':>7s} {'term':>5s} {'dRet':>6s} {'dLen':>6s} {'dTerm':>6s} "
          f"{'sameL':>6s} stats (paired standard errors of dRet dLen dTerm)")


@dataclasses.dataclass(frozen=True)
class Args:
  envs: tuple[str, ...] = tuple(envs.TASKS)
  candidates: Optional[tuple[str, ...]] = None
  """Profile names (registered or study candidates); None: all."""
  episodes: int = 256
  stats: bool = True
  """Compare episode statistics with exact (--no-stats: parity and timing only)."""
  more_states: int = 1024
  """Also check one-decision parity on this many states (0: off)."""
  dt_range: bool = True
  """Check δ_min / δ_max against exact in ctc mode."""
  steps: int = 40
  """Decisions per timed run."""
  rounds: int = 10
  """Timed runs per profile, round-robin over the env's profiles; the best is kept."""
  merge: bool = False
  """Keep the rows of --out for (env, profile) pairs not run now."""
  out: str = os.path.join(ROOT, "experiments", "results", "physics_study.json")


def main(argv=None):
  args = tyro.cli(Args, args=argv, description=__doc__)
  assert not jax.config.jax_enable_x64, "the study runs in float32"

  machine = (f"{platform.processor() or platform.machine()} CPU, {os.cpu_count()} cores, "
             f"jax {jax.__version__} ({jax.default_backend()})")
  print(f"# physics study on {machine}; {BATCH} envs, float32, mdp mode; load average "
        f"{os.getloadavg()[0]:.1f}", flush=True)
  rows = []
  for env_name in args.envs:
    registered = dict(physics.PROFILES[env_name])
    names = args.candidates or [*registered, *DEFAULT_CANDIDATES[env_name]]
    names = ["exact"] + [n for n in names if n != "exact"]  # statistics are relative to exact
    exact, timers, env_rows = None, [], []
    for name in names:
      profile = registered.get(name) or candidate(env_name, name)
      if profile is None:
        print(f"# {env_name}: no profile {name!r}", flush=True)
        continue
      row, timer, stats = evaluate(env_name, name, profile, args, exact)
      if name == "exact":
        exact = {"row": row, "stats": stats}
        if args.dt_range:
          exact["ctc"] = Batched(envs.make(env_name, mode="ctc", physics="exact"))
      if name in registered:
        row["why"] = profile.why
      print(f"# {env_name}/{name}: checked in {row['check_seconds']:.0f} s", flush=True)
      timers.append(timer), env_rows.append(row)
    # Timing last, round-robin, best of rounds: other jobs on the machine slow every profile alike.
    for _ in range(args.rounds):
      for timer in timers:
        timer.run()
    print(HEADER, flush=True)
    for row, timer in zip(env_rows, timers):
      row["decisions_per_s"] = timer.rate
      row["decisions_per_s_median"] = timer.median_rate
      print(fmt(row), flush=True)
    rows += env_rows
    del timers

  os.makedirs(os.path.dirname(args.out), exist_ok=True)
  stamp = time.strftime("%Y-%m-%d %H:%M")
  for row in rows:
    row["run"] = stamp
    row["timing_runs"] = f"{args.rounds} x {args.steps} decisions"
  if args.merge and os.path.exists(args.out):
    with open(args.out) as f:
      old = json.load(f)
    done = {(r["env"], r["profile"]) for r in rows}
    kept = [r for r in old["rows"] if (r["env"], r["profile"]) not in done]
    order = {e: i for i, e in enumerate(envs.TASKS)}
    rows = sorted(kept + rows, key=lambda r: order[r["env"]])  # stable: keeps each env's order
  result = {"machine": machine, "batch": BATCH, "precision": "float32", "mode": "mdp",
            "episodes": args.episodes if args.stats else None,
            "timing": f"best (and median) of {args.rounds} runs of {args.steps} decisions x {BATCH} "
                      f"envs, round-robin over each env's profiles; rows keep the run they came from",
            "load_average_end": os.getloadavg()[0],
            "parity_tolerance": {e: parity_tolerance(e) for e in envs.TASKS}, "rows": rows}
  with open(args.out, "w") as f:
    json.dump(result, f, indent=1)
  print(f"# wrote {args.out}")


if __name__ == "__main__":
  main()
