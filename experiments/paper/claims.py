"""The paper's claims 1-3 as numbers, per env, from ``train_modes.py``'s curves of one tag.

For every env with ``results/curves_<env>_<tag>.csv``:

  - per mode: decisions per seed reached, training-loop and compile seconds (run JSON), the
    deterministic evaluation's return per seed at the last decision count that every mode has
    evaluated (equal decisions), its mean ± s.d. over seeds;
  - the mean return of the training episodes over the last ``--window`` chunks up to that point
    (more episodes than the evaluation, the stochastic policy), mean ± s.d. over seeds;
  - the on-policy mean decision time (decisions collected, decision-weighted) of the chunks after
    the first quarter, as a multiple of Δ (min-max over seeds);
  - Welch's t-test over seeds, constrained against mdp and ctc, on both returns, each pair at the
    last decision count both have evaluated (a mode cut short still meets the others there).

    python experiments/paper/claims.py --tag gpu_h200_paper
Writes results/claims_<tag>.json and prints Markdown tables.
"""

from __future__ import annotations

import dataclasses
import json
import os
import warnings

import numpy as np
import scipy.stats
import tyro

import curves  # noqa: E402
from budget import TOLERANCE  # noqa: E402

import envs  # noqa: E402


@dataclasses.dataclass(frozen=True)
class Args:
  tag: tuple[str, ...] = ("gpu_h200_paper",)
  """Which runs; with several tags each mode comes from the first tag that has it (modes
  trained in different calls or on different cards), and --name names the JSON."""
  name: str | None = None
  envs: tuple[str, ...] = ("hopper", "walker2d", "ant")
  pool_seeds: bool = False
  """With several tags, a mode in more than one of them gets the seeds of all (runs of the same
  settings on other seeds, e.g. ``--seed 3``), instead of the first tag's alone."""
  window: int = 5
  """Training chunks (up to the common evaluation point) whose episode returns are averaged."""
  results: str = curves.RESULTS


def welch(a: np.ndarray, b: np.ndarray) -> dict:
  """Welch's t-test over seeds (two-sided); NaN where a side has fewer than 2 values."""
  a, b = a[np.isfinite(a)], b[np.isfinite(b)]
  if a.size < 2 or b.size < 2:
    return {"t": float("nan"), "p": float("nan")}
  t, p = scipy.stats.ttest_ind(a, b, equal_var=False)
  return {"t": float(t), "p": float(p)}


def at_steps(cols: dict, column: str, steps: float) -> np.ndarray:
  """Per seed, ``column`` at the chunk ending at ``steps`` decisions (NaN where absent)."""
  hit = cols["env_steps"] == steps
  return np.array([row[h][0] if h.any() else np.nan for row, h in zip(cols[column], hit)])


def window_mean(cols: dict, steps: float, window: int) -> np.ndarray:
  """Per seed, the mean training-episode return over the ``window`` chunks ending at ``steps``."""
  out = []
  for s in range(cols["env_steps"].shape[0]):
    idx = np.flatnonzero(cols["env_steps"][s] <= steps)[-window:]
    out.append(np.nanmean(cols["episode_return"][s][idx]) if idx.size else np.nan)
  return np.array(out)


def last_common(*modes: dict) -> float | None:
  """The last decision count every one of ``modes`` (curves.load columns) has evaluated."""
  common = set.intersection(*[set(c["env_steps"][np.isfinite(c["eval_return"])].tolist()) for c in modes])
  return float(max(common)) if common else None


def summarise(env: str, data: dict, run: dict, window: int) -> dict:
  """Per mode, returns at the last decision count all modes have evaluated (NaN where there is
  none, e.g. a mode cut short before the others' evaluation), and at its own last evaluation; each
  test compares its two modes at the last count both have evaluated."""
  common = last_common(*data.values())
  out = {"common_eval_decisions": common, "modes": {}, "tests": {}}
  for mode, cols in data.items():
    chunks = cols["env_steps"].shape[1]
    dt = cols["decision_dt"][:, chunks // 4:] / envs.default_config(env).target_decision_dt
    record = (run.get("modes") or {}).get(mode, {})
    own = last_common(cols)
    trained = float(np.nanmin(np.nanmax(cols["env_steps"], 1)))  # the decisions every seed reached
    ev = at_steps(cols, "eval_return", common) if common is not None else np.full(cols["env_steps"].shape[0], np.nan)
    tr = window_mean(cols, common if common is not None else np.inf, window)
    with np.errstate(all="ignore"), warnings.catch_warnings():
      warnings.simplefilter("ignore", RuntimeWarning)  # no common evaluation: NaN summaries
      out["modes"][mode] = {
          "decisions_per_seed": float(np.nanmax(cols["env_steps"])), "chunks": chunks,
          "train_seconds": record.get("train_seconds"), "compile_seconds": record.get("compile_seconds"),
          **{k: record[k] for k in ("train_seconds_by_tag", "compile_seconds_by_tag") if k in record},
          "ended": record.get("ended"), "device": record.get("device", run.get("device")),
          **({"tag": record["tag"]} if "tag" in record else {}), "eval_at_common": ev.tolist(), "eval_mean": float(np.nanmean(ev)),
          "eval_sd": float(np.nanstd(ev, ddof=1)), "train_window": tr.tolist(), "train_mean": float(np.nanmean(tr)),
          "train_sd": float(np.nanstd(tr, ddof=1)), "last_eval_decisions": own,
          "eval_at_last": at_steps(cols, "eval_return", own).tolist() if own is not None else None,
          "decision_dt_over_target": [float(np.nanmin(dt)), float(np.nanmax(dt))],
          "chunks_below_0.97": int(np.sum(dt < TOLERANCE)), "chunks_after_quarter": int(np.sum(np.isfinite(dt))),
          "trained_decisions": trained}
  if "constrained" in data:
    c = data["constrained"]
    for other in ("mdp", "ctc"):
      if other in data:
        o, at = data[other], last_common(c, data[other])
        end = min(out["modes"]["constrained"]["trained_decisions"], out["modes"][other]["trained_decisions"])
        test = {"decisions": at,
                "eval": welch(at_steps(c, "eval_return", at), at_steps(o, "eval_return", at)),
                "train_window": welch(window_mean(c, at, window), window_mean(o, at, window))} if at is not None else {}
        # the training episodes need no evaluation: also compared at the last count both trained to
        test.update(trained_decisions=end, train_window_end=welch(window_mean(c, end, window), window_mean(o, end, window)),
                    train_end_means=[float(np.nanmean(window_mean(x, end, window))) for x in (c, o)])
        out["tests"][f"constrained_vs_{other}"] = test
  return out


def _p(p: float) -> str:
  return f"{p:.2f}" if not p < 0.01 else f"{p:.1g}"


def table(env: str, s: dict) -> str:
  at = s["common_eval_decisions"]
  heading = f"evaluation at {at:,.0f} decisions per seed (the last all modes have)" if at is not None \
      else "no decision count every mode has evaluated: each mode at its own last evaluation"
  lines = [f"### {env}: {heading}", "",
           "| mode | device | decisions per seed | loop (compile) | eval per seed (mean ± s.d.) | training episodes, last "
           "chunks (mean ± s.d.) | on-policy δ/Δ after the first quarter |", "|---|---|---|---|---|---|---|"]
  for mode, m in s["modes"].items():
    loop = _loop_cell(m)
    values = m["eval_at_common"] if at is not None else (m["eval_at_last"] or [])
    where = "" if at is not None or m["last_eval_decisions"] is None else f" at {m['last_eval_decisions']:,.0f}"
    per_seed = (" / ".join(f"{x:.0f}" for x in values) + f" ({np.nanmean(values):.0f} ± "
                f"{np.nanstd(values, ddof=1):.0f}){where}") if len(values) else "none after the start"
    lines.append(f"| {mode} | {curves.card(m.get('device'))} | {m['decisions_per_seed']:,.0f} | {loop} | {per_seed} | "
                 f"{m['train_mean']:.0f} ± {m['train_sd']:.0f} | {m['decision_dt_over_target'][0]:.2f}–"
                 f"{m['decision_dt_over_target'][1]:.2f} ({m['chunks_below_0.97']} of {m['chunks_after_quarter']} "
                 f"seed-chunks < 0.97) |")
  for name, test in s["tests"].items():
    if "eval" in test:
      lines.append(f"\n{name} (at {test['decisions']:,.0f} decisions): eval Welch t = {test['eval']['t']:.2f}, "
                   f"p = {_p(test['eval']['p'])}; training episodes t = {test['train_window']['t']:.2f}, "
                   f"p = {_p(test['train_window']['p'])}")
    end = test["train_window_end"]
    if test.get("decisions") == test["trained_decisions"]:
      continue  # the line above already compares the training episodes there
    lines.append(f"\n{name}, training episodes at the end ({test['trained_decisions']:,.0f} decisions, last "
                 f"chunks): {test['train_end_means'][0]:.0f} against {test['train_end_means'][1]:.0f}, Welch t = "
                 f"{end['t']:.2f}, p = {_p(end['p'])}")
  return "\n".join(lines)


def _seconds(x) -> str:
  return "-" if x is None else f"{x:.0f} s"


def _loop_cell(m: dict) -> str:
  """The table's loop (compile) cell: one run's seconds, or with seeds pooled from several runs
  each run's, joined by " + " in the order of the tags; "-" where no run recorded them."""
  trains = m.get("train_seconds_by_tag", [m["train_seconds"]])
  if all(x is None for x in trains):
    return "-"
  compiles = m.get("compile_seconds_by_tag", [m["compile_seconds"]])
  return f"{' + '.join(map(_seconds, trains))} ({' + '.join(map(_seconds, compiles))})"


def main(argv=None) -> dict:
  a = tyro.cli(Args, args=argv, description=__doc__)
  name = curves.output_name(a.tag, a.name, "claims.py")
  results = {}
  for env in a.envs:
    data, run = curves.load_modes(env, a.tag, a.results, pool=a.pool_seeds)
    if not data:
      continue
    results[env] = summarise(env, data, run, a.window)
    print(table(env, results[env]) + "\n")
  if not results:
    raise SystemExit(f"claims.py: error: no curves for tag {' '.join(a.tag)!r} under {a.results}")
  out = os.path.join(a.results, f"claims_{name}.json")
  with open(out, "w") as f:
    json.dump({"tag": name if len(a.tag) == 1 else list(a.tag), "window": a.window, "results": results}, f, indent=1)
  print(f"wrote {out}")
  return results


if __name__ == "__main__":
  main()
