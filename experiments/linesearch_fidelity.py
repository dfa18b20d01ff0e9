"""Fidelity of a physics profile under each MJX line-search loop, in float32: the checks
tests/test_physics.py makes for ``exact`` under ``closed_form``, for any profile and loop.

For each environment, profile and loop (``envs/mjx_linesearch.py``):
  parity      one decision restarted from ~120 Gymnasium states, largest |error| of observation and
              reward, terminal flags equal (test_parity's tolerances: 2e-4, Ant 1e-3);
  statistics  random-policy episode statistics on 120 fixed episodes (Ant's cut at 50 decisions),
              judged against the spread of a nudged ``exact`` (the default loop)
              (``envs.fidelity.spread_check``, as test_physics).

    python experiments/linesearch_fidelity.py --physics fast --linesearch scan closed_form
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from typing import Literal

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ.get(
    "JAX_COMPILATION_CACHE_DIR", os.path.join(ROOT, ".jax_cache")))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)

import tyro  # noqa: E402

import envs  # noqa: E402
from envs import physics  # noqa: E402
from envs.config import LINESEARCH_LOOPS  # noqa: E402
from envs.fidelity import (ACTION_NUDGE, SHORT_STATS_EPISODES, Batched,  # noqa: E402
                           one_decision_errors, parity_passes, parity_tolerance,
                           short_random_policy_stats as stats, spread_check)


@dataclasses.dataclass(frozen=True)
class Args:
  envs: tuple[Literal[envs.ENV_NAMES], ...] = envs.ENV_NAMES
  physics: str = "fast"
  """Physics profile checked (``envs.physics``); the reference is always ``exact``."""
  linesearch: tuple[Literal[LINESEARCH_LOOPS], ...] = ("scan", "closed_form")
  """Line-search loops the profile runs under, one compile each."""
  out: str = os.path.join(ROOT, "experiments", "results", "linesearch_fidelity_<physics>.json")
  """JSON path (``<physics>`` is replaced), rewritten after each env."""


def main(args: Args) -> dict:
  if jax.config.jax_enable_x64:
    raise SystemExit("linesearch_fidelity.py: error: runs in float32; unset JAX_ENABLE_X64")
  try:
    for env_name in args.envs:  # a bad profile name fails here, before anything compiles
      physics.get(env_name, args.physics)
  except ValueError as e:
    raise SystemExit(f"linesearch_fidelity.py: error: {e}") from None
  path = args.out.replace("<physics>", args.physics)
  out = {"device": f"{jax.devices()[0].platform}:{jax.devices()[0].device_kind}",
         "physics": args.physics, "episodes": SHORT_STATS_EPISODES, "action_nudge": ACTION_NUDGE, "envs": {}}
  for env_name in args.envs:
    exact = Batched(envs.make(env_name, mode="mdp"))  # auto: the same states as scan
    reference, nudged = stats(exact, env_name), stats(exact, env_name, ACTION_NUDGE)
    obs_tol, rew_tol = parity_tolerance(env_name)
    rows = {}
    for loop in args.linesearch:
      start = time.perf_counter()
      c = Batched(envs.make(env_name, mode="mdp", physics=args.physics, linesearch=loop))
      err = one_decision_errors(c, env_name)
      check = spread_check(stats(c, env_name), reference, nudged)
      rows[loop] = {"obs_err": float(err["obs_err"]), "reward_err": float(err["reward_err"]),
                    "terminal_ok": bool(err["terminal_ok"]), "obs_tol": obs_tol, "reward_tol": rew_tol,
                    "parity_passes": parity_passes(err, env_name),
                    "statistics": check, "seconds": time.perf_counter() - start}
      print(f"{env_name} {args.physics}/{loop}: observation error {err['obs_err']:.3g} (tol "
            f"{obs_tol:g}), reward {err['reward_err']:.3g}; statistics − exact: " + ", ".join(
                f"{k} {v['fast_minus_exact']:+.3g} (bound {v['bound']:.3g})"
                for k, v in check.items() if k != "passes")
            + f"; {'passes' if rows[loop]['parity_passes'] and check['passes'] else 'FAILS'}",
            flush=True)
    out["envs"][env_name] = rows
    with open(path, "w") as f:
      json.dump(out, f, indent=1)
  return out


if __name__ == "__main__":
  main(tyro.cli(Args))
