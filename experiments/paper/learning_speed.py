"""Learning speed: wall-clock time for each mode to reach return thresholds.

Reads the curves of ``train_modes.py`` (``results/curves_<env>_<tag>.csv``) and, per env, threshold,
mode and seed, finds the first chunk whose return reaches the threshold, by two measures:

  eval   the deterministic evaluation (``eval_return``, every ``--eval-every-env-steps``), the number
         the table reports;
  train  the mean return of the training (stochastic) episodes that finished in that chunk (the
         table's last two columns; every chunk has it, so it times runs with few evaluations).

The clock, best first, by what the curves hold (named in the output as ``clock``):

  process        ``process_seconds``: since the process started (imports, compiles, evaluations
                 before the chunk included); the curves of runs from mid-December 2026 on;
  loop+compile   ``wall_seconds`` (the training loop, evaluations excluded) plus the mode's
                 compile seconds from ``run_<env>_<tag>.json``: a lower bound of the process clock;
  loop           ``wall_seconds`` alone, where the run record is missing.

All seeds of a mode trained at once (vmapped), so one mode's times are those of its three seeds
together. Where no seed reaches a threshold the best return reached and its time are reported.

    python experiments/paper/learning_speed.py --tag gpu_h200_paper
    python experiments/paper/learning_speed.py --tag cpu_small --threshold hopper=1000,1500
Writes results/learning_speed_<tag>.json and prints a Markdown table.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import warnings

import numpy as np
import tyro

import curves  # noqa: E402

THRESHOLDS = {"hopper": (2500.0, 3000.0), "walker2d": (3000.0, 4000.0), "ant": (3000.0,)}
"""The returns the paper-scale protocol times (the paper's Figs. 2 and 4 reach them within 1M)."""


def first_reach(values: np.ndarray, wall: np.ndarray, threshold: float) -> float | None:
  """Wall seconds of the first finite value >= threshold, or None."""
  hit = np.flatnonzero(np.isfinite(values) & (values >= threshold))
  return float(wall[hit[0]]) if hit.size else None


def best(values: np.ndarray, wall: np.ndarray) -> tuple[float, float]:
  """(best finite value, its wall seconds); (nan, nan) if none."""
  finite = np.isfinite(values)
  if not finite.any():
    return math.nan, math.nan
  i = int(np.nanargmax(np.where(finite, values, -np.inf)))
  return float(values[i]), float(wall[i])


def clock(data: dict, run: dict) -> tuple[str, dict]:
  """(name, {mode: seconds (seeds, chunks)}): the best clock the curves and run record give."""
  if all("process_seconds" in cols and np.isfinite(cols["process_seconds"]).any() for cols in data.values()):
    return "process", {mode: cols["process_seconds"] for mode, cols in data.items()}
  compiled = {mode: ((run.get("modes") or {}).get(mode) or {}).get("compile_seconds") for mode in data}
  if all(c is not None for c in compiled.values()):
    return "loop+compile", {mode: cols["wall_seconds"] + compiled[mode] for mode, cols in data.items()}
  return "loop", {mode: cols["wall_seconds"] for mode, cols in data.items()}


def summarise(data: dict, threshold: float, times: dict) -> dict:
  """{mode: summary} for one env's curves (``curves.load`` output), timed by ``times``
  ({mode: seconds (seeds, chunks)}, from ``clock``)."""
  out = {}
  for mode, cols in data.items():
    seeds = []
    seconds = times[mode]
    for s in range(cols["wall_seconds"].shape[0]):
      wall, ev, tr = seconds[s], cols["eval_return"][s], cols["episode_return"][s]
      best_eval, best_eval_s = best(ev, wall)
      seeds.append(dict(seed=s, eval_reach_s=first_reach(ev, wall, threshold),
                        train_reach_s=first_reach(tr, wall, threshold), best_eval=best_eval,
                        best_eval_s=best_eval_s, final_eval=float(ev[np.isfinite(ev)][-1]) if np.isfinite(ev).any()
                        else math.nan, wall_s=float(np.nanmax(wall)),
                        decisions=float(np.nanmax(cols["env_steps"][s]))))
    with np.errstate(all="ignore"), warnings.catch_warnings():
      warnings.simplefilter("ignore", RuntimeWarning)  # chunks without an evaluation: all-NaN columns
      mean_eval = np.nanmean(cols["eval_return"], 0)  # over seeds, at chunks with an evaluation
      wall_mean = np.nanmean(seconds, 0)
    reached = [x["eval_reach_s"] for x in seeds if x["eval_reach_s"] is not None]
    train_reached = [x["train_reach_s"] for x in seeds if x["train_reach_s"] is not None]
    out[mode] = dict(threshold=threshold, seeds=seeds, seeds_reached=len(reached), num_seeds=len(seeds),
                     first_seed_reach_s=min(reached) if reached else None,
                     train_seeds_reached=len(train_reached),
                     train_first_seed_reach_s=min(train_reached) if train_reached else None,
                     seed_mean_reach_s=first_reach(mean_eval, wall_mean, threshold),
                     best_seed_mean_eval=best(mean_eval, wall_mean)[0])
  return out


def _fmt_s(x) -> str:
  return "-" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.0f} s"


def table(results: dict) -> str:
  lines = ["| env | mode | threshold | clock | seeds reaching it (eval) | first seed | mean over seeds | best eval per seed (at) "
           "| seeds reaching it (training episodes) | first seed |",
           "|---|---|---|---|---|---|---|---|---|---|"]
  for env, by_env in results.items():
    for threshold, modes in by_env["thresholds"].items():
      for mode, r in modes.items():
        per_seed = ", ".join(f"{x['best_eval']:.0f} ({_fmt_s(x['best_eval_s'])})" for x in r["seeds"])
        lines.append(f"| {env} | {mode} | {threshold} | {by_env['clock']} | {r['seeds_reached']}/{r['num_seeds']} | "
                     f"{_fmt_s(r['first_seed_reach_s'])} | {_fmt_s(r['seed_mean_reach_s'])} "
                     f"(best {r['best_seed_mean_eval']:.0f}) | {per_seed} | {r['train_seeds_reached']}/{r['num_seeds']} | "
                     f"{_fmt_s(r['train_first_seed_reach_s'])} |")
  return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class Args:
  tag: tuple[str, ...] = ("gpu",)
  """Which runs; with several tags each mode comes from the first tag that has it, and --name
  names the JSON."""
  name: str | None = None
  envs: tuple[str, ...] = tuple(THRESHOLDS)
  threshold: tuple[str, ...] = ()
  """Thresholds to override, as ENV=RETURN[,RETURN...] (e.g. hopper=1000,1500)."""
  results: str = curves.RESULTS


def _error(message: str):
  raise SystemExit(f"learning_speed.py: error: {message}")


def main(argv=None) -> dict:
  a = tyro.cli(Args, args=argv, description=__doc__)
  thresholds = dict(THRESHOLDS)
  for item in a.threshold:
    env, _, values = item.partition("=")
    try:
      thresholds[env] = tuple(float(v) for v in values.split(","))
    except ValueError:
      _error(f"--threshold wants ENV=RETURN[,RETURN...], got {item!r}")
  written = curves.output_name(a.tag, a.name, "learning_speed.py")
  results = {}
  for env in a.envs:
    data, run = curves.load_modes(env, a.tag, a.results)
    if data:
      if env not in thresholds:
        _error(f"no threshold for {env}; pass --threshold {env}=RETURN")
      name, times = clock(data, run)
      results[env] = {"clock": name, "thresholds": {f"{t:.0f}": summarise(data, t, times) for t in thresholds[env]}}
      devices = {mode: r["device"] for mode, r in (run.get("modes") or {}).items() if r.get("device")}
      if devices or run.get("device"):
        results[env]["device"] = devices or run["device"]  # each mode's card where the modes come from several
  if not results:
    _error(f"no curves for tag {' '.join(a.tag)!r} under {a.results}")
  out = os.path.join(a.results, f"learning_speed_{written}.json")
  with open(out, "w") as f:
    json.dump({"tag": written if len(a.tag) == 1 else list(a.tag), "results": results}, f, indent=1)
  print(table(results))
  print(f"wrote {out}")
  return results


if __name__ == "__main__":
  main()
