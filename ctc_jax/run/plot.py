"""Learning curves of a run directory: ``python -m ctc_jax.run.plot RUN_DIR`` writes RUN_DIR/curves.png.

From ``metrics.jsonl``: episode return (train episodes finished in each chunk, and the
deterministic evaluation) against env steps (decisions summed over environments) and against
seconds since the process started (compilation included); decisions per episode, mean decision
time n·δ (with the target Δ of the constrained mode), λ and the entropy temperature α against env
steps.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sys
from typing import Any, Optional

import matplotlib
import tyro

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen first)

from ctc_jax.run.logger import CONFIG_FILE, read_metrics  # noqa: E402

CURVES_FILE = "curves.png"


def _series(records: list[dict[str, Any]], name: str, x: str = "env_steps") -> tuple[list[float], list[float]]:
  pairs = [(r[x], r[name]) for r in records if r.get(name) is not None and r.get(x) is not None]
  return [p[0] for p in pairs], [p[1] for p in pairs]


def _line(ax, records, name, label, x: str = "env_steps", **style) -> None:
  """One line per seed (a run of several seeds), in one colour under one label."""
  for seed in sorted({r.get("seed") or 0 for r in records}):
    xs, ys = _series([r for r in records if (r.get("seed") or 0) == seed], name, x)
    if xs:
      (line,) = ax.plot(xs, ys, label=label, marker="o" if len(xs) < 30 else None, markersize=3, **style)
      style, label = {**style, "color": line.get_color()}, None


def _config(run_dir: pathlib.Path) -> dict[str, Any]:
  try:
    return json.loads((run_dir / CONFIG_FILE).read_text())
  except (OSError, json.JSONDecodeError):
    return {}


def plot_run(run_dir: str | pathlib.Path, out: Optional[str | pathlib.Path] = None) -> pathlib.Path:
  """Draws the run's learning curves; returns the PNG's path (default RUN_DIR/curves.png)."""
  run_dir = pathlib.Path(run_dir)
  out = pathlib.Path(out) if out is not None else run_dir / CURVES_FILE
  metrics = read_metrics(run_dir)
  train, evals = metrics["train"], metrics["eval"]
  config = _config(run_dir)
  env_config = config.get("env_config", {})

  fig, axes = plt.subplots(2, 3, figsize=(15, 7))
  ax = axes[0, 0]
  _line(ax, train, "episode_return", "train episodes")
  _line(ax, evals, "eval_return", "eval (deterministic)")
  ax.set_ylabel("episode return")
  ax = axes[0, 1]
  _line(ax, train, "episode_return", "train episodes", x="process_seconds")
  _line(ax, evals, "eval_return", "eval (deterministic)", x="process_seconds")
  ax.set_ylabel("episode return")
  ax.set_xlabel("seconds since the process started")
  ax = axes[0, 2]
  _line(ax, train, "episode_decisions", "train episodes")
  _line(ax, evals, "eval_decisions", "eval (deterministic)")
  ax.set_ylabel("decisions per episode")
  ax = axes[1, 0]
  if _series(train, "decision_dt_ratio")[1]:  # contextual Δ: each decision against its episode's Δ
    _line(ax, train, "decision_dt_ratio", "train (all decisions)")
    _line(ax, evals, "eval_decision_dt_ratio", "eval (deterministic, Δ over the range)")
    ax.axhline(1.0, color="k", linestyle="--", linewidth=1, label="each episode's Δ")
    ax.set_ylabel("mean decision time n·δ / Δ")
  else:
    _line(ax, train, "decision_dt", "train (all decisions)")
    _line(ax, evals, "eval_decision_dt", "eval (deterministic)")
    if env_config.get("mode") == "constrained" and "target_decision_dt" in env_config:
      ax.axhline(env_config["target_decision_dt"], color="k", linestyle="--", linewidth=1,
                 label=f"target Δ = {env_config['target_decision_dt']:g} s")
    ax.set_ylabel("mean decision time n·δ (s)")
  for ax, name, label in ((axes[1, 1], "lam", "Lagrange multiplier λ"),
                          (axes[1, 2], "alpha", "entropy temperature α")):
    _line(ax, train, name, label.split()[-1])
    values = _series(train, name)[1]
    if values and min(values) > 0:  # λ and α move over decades; λ is 0 outside the constrained mode
      ax.set_yscale("log")
    ax.set_ylabel(label)
  for ax in axes.flat:
    ax.grid(alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
      ax.legend(fontsize=8)
  for ax in (axes[0, 0], axes[0, 2], *axes[1]):
    ax.set_xlabel("env steps (decisions, all envs)")
    ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))  # step counts' digits would collide
  title = " ".join(str(part) for part in (config.get("env"), env_config.get("mode")) if part)
  fig.suptitle(f"{title}   [{run_dir.name}]" if title else run_dir.name)
  fig.tight_layout()
  fig.savefig(out, dpi=100)
  plt.close(fig)
  return out


@dataclasses.dataclass(frozen=True)
class Args:
  run_dir: tyro.conf.Positional[str]
  """Run directory holding metrics.jsonl."""
  out: Optional[str] = None
  """PNG path; None: RUN_DIR/curves.png."""


def main(argv: Optional[list[str]] = None) -> int:
  args = tyro.cli(Args, args=argv, prog="python -m ctc_jax.run.plot", description=__doc__.splitlines()[0])
  if not (pathlib.Path(args.run_dir) / "metrics.jsonl").exists():
    print(f"error: no metrics.jsonl in {args.run_dir}", file=sys.stderr)
    return 2
  print(plot_run(args.run_dir, args.out))
  return 0


if __name__ == "__main__":
  sys.exit(main())
