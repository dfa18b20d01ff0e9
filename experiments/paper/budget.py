"""Does the constrained mode hold its budget? Per env and seed, from train_modes.py's curves.

After the first quarter of the chunks it checks every chunk's on-policy mean decision time (the
decisions collected, decision-weighted) and every evaluation's (deterministic policy) against
0.97·Δ, and draws both with λ against total decisions. ``--pool K`` checks the mean of each K
consecutive chunks instead (a window K times as long; chunks hold equal numbers of decisions), to see
on what time scale the budget holds.

    python experiments/paper/budget.py --tag cpu_budget --envs hopper walker2d ant [--pool 2]
Writes results/budget_<tag>.json and results/budget_<tag>.png (budget_<tag>_pool<K>.json, no figure,
with --pool).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib

import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import tyro  # noqa: E402

import curves  # noqa: E402

import envs  # noqa: E402
from ctc_jax.run.logger import write_json  # noqa: E402

TOLERANCE = 0.97


@dataclasses.dataclass(frozen=True)
class Args:
  tag: str = "cpu_budget"
  envs: tuple[str, ...] = ("hopper", "walker2d", "ant")
  mode: str = "constrained"
  pool: int = 1
  results: pathlib.Path = pathlib.Path(curves.RESULTS)


def check(table: dict[str, np.ndarray], target: float, pool: int = 1) -> dict:
  """Per seed: the chunks after the first quarter and the evaluations there, against 0.97·Δ; with
  ``pool`` > 1 the on-policy check is on the means of consecutive blocks of that many chunks (a
  trailing partial block dropped)."""
  if pool < 1:
    raise ValueError(f"pool must be >= 1, got {pool}")
  chunks = table["decision_dt"].shape[1]
  start = chunks // 4
  out = []
  for s in range(table["decision_dt"].shape[0]):
    on_policy = table["decision_dt"][s, start:]
    on_policy = on_policy[np.isfinite(on_policy)]
    on_policy = on_policy[:len(on_policy) // pool * pool].reshape(-1, pool).mean(axis=1)
    evals = table["eval_decision_dt"][s, start:]
    evals = evals[np.isfinite(evals)]
    returns = table["eval_return"][s]
    returns = returns[np.isfinite(returns)]
    out.append({
        "chunks_checked": int(len(on_policy)), "evals_checked": int(len(evals)),
        "on_policy_min": float(on_policy.min()), "on_policy_mean": float(on_policy.mean()),
        "on_policy_chunks_below": int(np.sum(on_policy < TOLERANCE * target)),
        "eval_min": float(evals.min()) if len(evals) else None,
        "eval_evals_below": int(np.sum(evals < TOLERANCE * target)),
        "eval_return_last": float(returns[-1]) if len(returns) else None,
        "lam_last": float(table["lam"][s, np.isfinite(table["lam"][s])][-1])})
  return {"target_decision_dt": target, "threshold": TOLERANCE * target, "first_chunk_checked": start,
          "pool": pool,
          "holds": all(r["on_policy_chunks_below"] == 0 and r["eval_evals_below"] == 0 for r in out),
          "seeds": out}


def main(args: Args) -> dict:
  result, panels = {}, []
  for env in args.envs:
    path = args.results / f"curves_{env}_{args.tag}.csv"
    if not path.exists():
      print(f"skip {env}: no {path}")
      continue
    table = curves.load(str(path))[args.mode]
    target = envs.default_config(env).target_decision_dt
    result[env] = check(table, target, args.pool)
    panels.append((env, table, target))
    for s, r in enumerate(result[env]["seeds"]):
      print(f"{env} seed {s}: on-policy min {r['on_policy_min']:.5f} ({r['on_policy_chunks_below']} of "
            f"{r['chunks_checked']} {'chunks' if args.pool == 1 else f'blocks of {args.pool} chunks'} < {TOLERANCE}Δ), eval min {r['eval_min']} "
            f"({r['eval_evals_below']} of {r['evals_checked']} below), λ {r['lam_last']:.3g}")
  if args.pool > 1:
    write_json(args.results / f"budget_{args.tag}_pool{args.pool}.json", result)
    return result
  fig, axes = plt.subplots(2, len(panels), figsize=(4.5 * len(panels), 6), squeeze=False)
  for col, (env, table, target) in enumerate(panels):
    steps = table["env_steps"]
    ax = axes[0, col]
    for s in range(steps.shape[0]):
      ax.plot(steps[s], table["decision_dt"][s], color=f"C{s}", label=f"seed {s}, collected")
      ok = np.isfinite(table["eval_decision_dt"][s])
      ax.plot(steps[s][ok], table["eval_decision_dt"][s][ok], "o--", color=f"C{s}", ms=3,
              label=f"seed {s}, eval (deterministic)")
    ax.axhline(target, color="k", lw=1, label="Δ")
    ax.axhline(TOLERANCE * target, color="k", lw=1, ls=":", label=f"{TOLERANCE}·Δ")
    ax.axvline(steps[0, result[env]["first_chunk_checked"]], color="gray", lw=0.8, ls="--")
    ax.set_title(f"{env}: mean decision time (s)")
    ax.legend(fontsize=6)
    ax = axes[1, col]
    for s in range(steps.shape[0]):
      ax.plot(steps[s], table["lam"][s], color=f"C{s}")
    ax.set_title("λ")
    ax.set_xlabel("decisions per seed")
  run = json.loads((args.results / f"run_{panels[0][0]}_{args.tag}.json").read_text()) if panels else {}
  a = run.get("args", {})
  where = ", ".join(x for x in (run.get("device", "?"), run.get("host")) if x)
  fig.suptitle(f"constrained mode, tag {args.tag} ({where}; {a.get('seeds', '?')} seeds × "
               f"{a.get('num_envs', '?')} envs)", fontsize=9)
  fig.tight_layout()
  fig.savefig(args.results / f"budget_{args.tag}.png", dpi=110)
  write_json(args.results / f"budget_{args.tag}.json", result)
  return result


if __name__ == "__main__":
  main(tyro.cli(Args))
