"""Learning benchmark: return against env steps and against wall clock, one card, seeds vmapped.

Each (env, mode) is one ``train.py`` process (its seeds trained together, ``--num-seeds``), so
every time is from that process's start: imports and compilation count. The deterministic
evaluations of each seed become one row of ``results/learning_<card>.json``:

    {"recipe", "env", "mode", "seed", "num_envs", "card", "options", "evals":
     [[env_steps, seconds_since_process_start, return, mean_decision_dt], ...]}

where the seconds are when the evaluated policy was taken (the end of the chunk it follows).
Rows of other (recipe, env, mode) keys already in the file are kept, so envs run in different
calls collect into one file. ``learning_<card>_<env>.png`` plots return against wall clock.

    python experiments/benchmarks/bench_learning.py --envs hopper --recipe fast --minutes 3
    python experiments/benchmarks/bench_learning.py --envs hopper --recipe fast_n3 --minutes 3 -- \\
        --recipe fast --n-step 3
Options after ``--`` go to train.py as they are (the recipe's name labels them).
``python experiments/benchmarks/bench_learning.py --table`` prints the committed files as tables: return at
1M env steps and at 3, 5 and 10 minutes from the process start, mean ± s.d. over seeds.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import shlex
import signal
import statistics
import subprocess
import sys

import tyro

from ctc_jax.cli import RECIPES
from ctc_jax.run.logger import read_metrics, write_json
from ctc_jax.saved import card_label

ROOT = pathlib.Path(__file__).resolve().parents[2]
RESULTS = ROOT / "experiments" / "results"


@dataclasses.dataclass(frozen=True)
class Args:
  recipe: str
  """A row's ``recipe``: a train.py recipe (``fast``, ``sac``, ``paper``: passed as --recipe) with
  the options after ``--``, or any other name for those options alone (on train.py's defaults)."""
  envs: tuple[str, ...] = ("hopper", "walker2d", "ant")
  modes: tuple[str, ...] = ("mdp",)
  num_seeds: int = 3
  seed: int = 0
  minutes: float = 10.0
  """Each run's training budget (train.py --max-minutes; compilation and imports come on top)."""
  total_env_steps: int = 10_000_000
  eval_every_env_steps: int = 100_000
  """Evaluation cadence (train.py's; its default, a tenth of the budget, is too sparse here)."""
  log_dir: str = "runs/bench_learning"
  out: str = str(RESULTS)
  card: str = ""
  """Label of the machine in the file name and rows; empty: the GPU's device kind, e.g. h100."""


def rows_of(run_dir: pathlib.Path, recipe: str, options: list[str]) -> list[dict]:
  """One row per seed from a train.py run directory (its config.json and metrics.jsonl)."""
  config = json.loads((run_dir / "config.json").read_text())
  derived, args = config["derived"], config["args"]
  evals: dict[int, list] = {}
  for record in read_metrics(run_dir, ("eval",))["eval"]:
    evals.setdefault(int(record.get("seed", args["train"]["seed"])), []).append(
        [int(record["env_steps"]), float(record["process_seconds"]), float(record["eval_return"]),
         float(record["eval_decision_dt"])])
  card = card_label(derived["device_kind"]) if derived["backend"] != "cpu" else "cpu"
  return [{"recipe": recipe, "env": config["env"], "mode": args["mode"], "seed": seed,
           "num_envs": config["train"]["num_envs"], "card": card, "options": shlex.join(options),
           "evals": sorted(points)} for seed, points in sorted(evals.items())]


def merge(path: pathlib.Path, rows: list[dict]) -> list[dict]:
  """The rows of ``path`` whose (recipe, env, mode) ``rows`` do not bring, then ``rows``."""
  new = {(r["recipe"], r["env"], r["mode"]) for r in rows}
  kept = json.loads(path.read_text())["rows"] if path.exists() else []
  return [r for r in kept if (r["recipe"], r["env"], r["mode"]) not in new] + rows


def plot(path: pathlib.Path, rows: list[dict], env: str) -> None:
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  fig, ax = plt.subplots(figsize=(7, 4))
  recipes = sorted({(r["recipe"], r["mode"]) for r in rows if r["env"] == env})
  for i, (recipe, mode) in enumerate(recipes):
    for r in (r for r in rows if r["env"] == env and (r["recipe"], r["mode"]) == (recipe, mode)):
      seconds, returns = [p[1] for p in r["evals"]], [p[2] for p in r["evals"]]
      ax.plot(seconds, returns, color=f"C{i}", alpha=0.8, label=f"{recipe} ({mode})" if r["seed"] == min(
          x["seed"] for x in rows if x["env"] == env and (x["recipe"], x["mode"]) == (recipe, mode)) else None)
  ax.set(xlabel="seconds since process start", ylabel="deterministic return", title=f"{env}")
  ax.grid(alpha=0.3)
  ax.legend(fontsize=8)
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)


STEPS, MINUTES = 1_000_000, (3, 5, 10)


def at_steps(evals: list, steps: int):
  """The return of the evaluation nearest ``steps`` env steps, or None where none is within 5 %."""
  near = min(evals, key=lambda e: abs(e[0] - steps), default=None)
  return near[2] if near is not None and abs(near[0] - steps) <= 0.05 * steps else None


def by_seconds(evals: list, seconds: float):
  """The return of the last evaluation taken by ``seconds`` after the process start, or None where
  the run ended before 95 % of that (the time was not reached)."""
  before = [e for e in evals if e[1] <= seconds]
  return before[-1][2] if before and evals[-1][1] >= 0.95 * seconds else None


def table(rows: list[dict]) -> str:
  """Markdown: per (recipe, env, mode, card), the return at 1M env steps (the nearest evaluation)
  and by 3, 5 and 10 minutes from the process start (the last evaluation by then): mean ± s.d. over
  seeds; — where a run has no such point."""
  def cell(values):
    if any(v is None for v in values):
      return "—"
    if len(values) == 1:
      return f"{values[0]:.0f}"
    return f"{statistics.mean(values):.0f} ± {statistics.stdev(values):.0f}"
  keys = sorted({(r["env"], r["recipe"], r["mode"], r["card"]) for r in rows})
  lines = ["| env | recipe | mode | card | seeds | 1M env steps | " + " | ".join(f"{m} min" for m in MINUTES) + " |",
           "|" + " --- |" * (6 + len(MINUTES))]
  for env, recipe, mode, card in keys:
    group = [r for r in rows if (r["env"], r["recipe"], r["mode"], r["card"]) == (env, recipe, mode, card)]
    cells = [cell([at_steps(r["evals"], STEPS) for r in group])]
    cells += [cell([by_seconds(r["evals"], 60 * m) for r in group]) for m in MINUTES]
    lines.append(f"| {env} | {recipe} | {mode} | {card} | {len(group)} | " + " | ".join(cells) + " |")
  return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
  argv = sys.argv[1:] if argv is None else argv
  if argv[:1] == ["--table"]:  # print the committed results as the README's table
    for path in sorted(RESULTS.glob("learning_gpu_*.json")):
      print(f"{path.relative_to(ROOT)}:\n{table(json.loads(path.read_text())['rows'])}\n")
    return 0
  split = argv.index("--") if "--" in argv else len(argv)
  args, options = tyro.cli(Args, args=argv[:split]), argv[split + 1:]
  out = pathlib.Path(args.out)
  out.mkdir(parents=True, exist_ok=True)
  code = 0
  for env in args.envs:
    for mode in args.modes:
      run_dir = pathlib.Path(args.log_dir) / f"{args.recipe}-{env}-{mode}"
      command = [sys.executable, str(ROOT / "train.py"), "--env", env, "--mode", mode,
                 "--num-seeds", str(args.num_seeds), "--seed", str(args.seed),
                 "--max-minutes", str(args.minutes), "--total-env-steps", str(args.total_env_steps),
                 "--log-dir", str(run_dir.parent), "--run-name", run_dir.name, "--no-progress",
                 "--checkpoint-every", "0", "--eval-every-env-steps", str(args.eval_every_env_steps),
                 *(["--recipe", args.recipe] if args.recipe in RECIPES else []), *options]
      print("+", shlex.join(command), flush=True)
      returned, interrupted = train(command)
      if not (run_dir / "metrics.jsonl").exists():
        print(f"bench_learning: {env} {mode} wrote no metrics (exit {returned})", file=sys.stderr)
        code = code or returned or 1
        continue
      rows = rows_of(run_dir, args.recipe, options)
      card = args.card or rows[0]["card"]
      path = out / f"learning_{card}.json"
      merged = merge(path, [{**r, "card": card} for r in rows])
      write_json(path, {"rows": merged})
      plot(out / f"learning_{card}_{env}.png", merged, env)
      for r in rows:
        last = r["evals"][-1] if r["evals"] else None
        print(f"{r['recipe']} {env} {mode} seed {r['seed']}: {len(r['evals'])} evals, last {last}", flush=True)
      code = code or returned
      if interrupted:
        return 130
  return code


def train(command: list[str]) -> tuple[int, bool]:
  """Runs train.py; a Ctrl-C (or ``timeout -s INT``) here is passed on to it, whose evaluations so
  far are then kept as rows like a finished run's. train.py runs in its own session, so that it gets
  the one signal passed on, never a second one from the terminal's or timeout's process group
  (which would abort it). Returns (exit code, whether interrupted)."""
  process = subprocess.Popen(command, start_new_session=True)
  try:
    return process.wait(), False
  except KeyboardInterrupt:
    if process.poll() is None:
      process.send_signal(signal.SIGINT)  # train.py evaluates, saves and exits within a call
    return process.wait(), True


if __name__ == "__main__":
  sys.exit(main())
