"""One policy for every budget: a contextual-Δ run swept over a grid of Δ, beside specialists.

The contextual run (``train.py --target-decision-dt-range LO HI``) is evaluated at every Δ of
``--targets`` (inside the range and beyond it), each seed on the same evaluation keys; each
specialist (a constrained run trained at one Δ) at its own Δ. One row per (run, seed, Δ):

    {"run", "kind" (contextual | specialist), "env", "seed", "target", "return", "decisions",
     "decision_dt", "ratio" (mean decision time / Δ), "guard_share", "rule_decision_dt", "card"}

in ``results/contextual_<card>_<env>.json``, and ``contextual_<card>_<env>.png``: return against Δ
and return against decisions per episode (the trade-off a user reads to pick a budget).

    python experiments/paper/contextual.py --contextual runs/hopper-ctx --specialists runs/h-006 runs/h-008 \\
        --targets 0.004 0.006 0.008 0.011 0.016 0.02 --episodes 16
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import Optional

import jax
import numpy as np
import tyro

from ctc_jax import saved
from ctc_jax.evaluate import make_evaluate_policy, make_sweep
from ctc_jax.run.logger import write_json

RESULTS = pathlib.Path(__file__).resolve().parent.parent / "results"


@dataclasses.dataclass(frozen=True)
class Args:
  contextual: str
  """The contextual-Δ run directory."""
  targets: tuple[float, ...]
  """Δ (s) to sweep the contextual policy over."""
  specialists: tuple[str, ...] = ()
  """Run directories of constrained runs, each at one Δ, to compare against."""
  episodes: int = 16
  """Evaluation episodes per seed and Δ."""
  seed: int = 0
  out: str = str(RESULTS)


def _rows(metrics, run: str, kind: str, env: str, seed: int, targets, card: str) -> list[dict]:
  get = lambda name: np.atleast_1d(np.asarray(metrics[name], np.float64))
  ret, decisions, dt = get("eval_return"), get("eval_decisions"), get("eval_decision_dt")
  return [{"run": run, "kind": kind, "env": env, "seed": seed, "target": float(t), "return": float(ret[i]),
           "decisions": float(decisions[i]), "decision_dt": float(dt[i]), "ratio": float(dt[i] / t),
           "guard_share": float(get("eval_guard_share")[i]),
           "rule_decision_dt": float(get("eval_rule_decision_dt_tanh_mean")[i]), "card": card}
          for i, t in enumerate(targets)]


def evaluate_runs(args: Args) -> list[dict]:
  """The rows of the contextual run's sweep and of each specialist at its Δ."""
  key = jax.random.PRNGKey(args.seed)
  run = saved.load(args.contextual)
  config = run.config.replace(eval_envs=args.episodes)
  if config.dual.target_decision_dt_range is None:
    raise ValueError(f"{args.contextual} was not trained under contextual Δ (no --target-decision-dt-range)")
  card = run.card
  sweep = jax.jit(make_sweep(config, run.env, args.targets))
  rows = []
  for seed in range(run.num_seeds):
    rows += _rows(sweep(run.seed_policy(seed), key), run.run_dir.name, "contextual", run.env.name, seed,
                  args.targets, card)
  for path in args.specialists:
    spec_run = saved.load(path)
    if spec_run.config.dual.target_decision_dt_range is not None:
      raise ValueError(f"{path} is a contextual run; a specialist trains at one Δ")
    target = spec_run.env.config.target_decision_dt
    evaluate = jax.jit(make_evaluate_policy(spec_run.config.replace(eval_envs=args.episodes), spec_run.env))
    for seed in range(spec_run.num_seeds):
      rows += _rows(evaluate(spec_run.seed_policy(seed), key), spec_run.run_dir.name, "specialist",
                    spec_run.env.name, seed, [target], card)
  return rows


def plot(rows: list[dict], path: pathlib.Path) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, axes = plt.subplots(1, 2, figsize=(11, 4))
  for kind, marker in (("contextual", "o-"), ("specialist", "s")):
    mine = [r for r in rows if r["kind"] == kind]
    targets = sorted({r["target"] for r in mine})
    for x_name, ax in (("target", axes[0]), ("decisions", axes[1])):
      by = [[r for r in mine if r["target"] == t] for t in targets]
      xs = [np.mean([r[x_name] for r in group]) for group in by]
      ys = [np.mean([r["return"] for r in group]) for group in by]
      sd = [np.std([r["return"] for r in group], ddof=1) if len(group) > 1 else 0.0 for group in by]
      if xs:
        ax.errorbar(xs, ys, yerr=sd, fmt=marker, capsize=3, label=f"{kind} (mean ± s.d. over seeds)")
  axes[0].set_xlabel("target mean decision time Δ (s)")
  axes[0].set_xscale("log")
  axes[1].set_xlabel("decisions per episode")
  for ax in axes:
    ax.set_ylabel("deterministic evaluation return")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


def main(args: Optional[Args] = None) -> list[dict]:
  args = args or tyro.cli(Args)
  if not args.targets or min(args.targets) <= 0:
    raise SystemExit("contextual.py: error: --targets needs one or more Δ > 0 (s)")
  rows = evaluate_runs(args)
  out = pathlib.Path(args.out)
  name = f"contextual_{rows[0]['card']}_{rows[0]['env']}"
  write_json(out / f"{name}.json", {"rows": rows})
  plot(rows, out / f"{name}.png")
  for r in rows:
    print(f"{r['kind']:10s} {r['run'][:28]:28s} seed {r['seed']} Δ={r['target']:.4g}s return {r['return']:8.1f} "
          f"decisions {r['decisions']:6.0f} n·δ/Δ {r['ratio']:.3f} guard {r['guard_share']:.2f}")
  return rows


if __name__ == "__main__":
  main()
