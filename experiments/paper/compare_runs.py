"""Two groups of constrained runs side by side: does B keep more chunks at the budget than A, and at
what return? One row per seed-run, a Mann–Whitney test on each, and the settings the groups differ in.

    python experiments/paper/compare_runs.py --name margin15_ant \
        --a ant:cpu_margin8_ant_ls10k ant:cpu_margin8_s23 --b ant:cpu_margin15_ant ant:cpu_margin15_ant_s23

A run is ``env:tag`` (its curves CSV and run record in results/); each holds one or more seeds. The
runs pair by position: ``--a``'s i-th and ``--b``'s i-th are the same env and seeds. Per seed-run:
chunks below 0.97·Δ after the first quarter (``budget.check``) and the mean of the last 3
evaluation returns. Chunks below are pooled over envs (one-sided test, B fewer than A);
returns are compared within each env (two-sided). A training setting that differs within a pair is
listed under ``differs``; one not named in ``--varied`` is a confound, and the script says so (a
replay buffer as large as the run counts as equal to any larger one). Writes
results/compare_<name>.json.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np
import tyro
from scipy import stats

import budget  # noqa: E402
import curves  # noqa: E402

import envs  # noqa: E402
from ctc_jax.run.logger import write_json  # noqa: E402


@dataclasses.dataclass(frozen=True)
class Args:
  a: tuple[str, ...]
  b: tuple[str, ...]
  name: str
  varied: tuple[str, ...] = ("dual_margin",)
  mode: str = "constrained"
  last_evals: int = 3
  results: pathlib.Path = pathlib.Path(curves.RESULTS)


def seed_runs(spec: str, mode: str, last: int, results: pathlib.Path) -> tuple[list[dict], dict]:
  """Per seed of one run: env, tag, seed, chunks below, worst chunk / Δ, mean of the last evals."""
  env, sep, tag = spec.partition(":")
  if not sep or not env or not tag:
    raise SystemExit(f"{spec!r}: a run is env:tag, e.g. ant:cpu_margin8_s23")
  record = curves.run_record(env, tag, str(results))
  path = results / f"curves_{env}_{tag}.csv"
  if not record or not path.exists():
    raise SystemExit(f"{spec}: needs {results}/run_{env}_{tag}.json and {path.name}")
  tables = curves.load(str(path))
  if mode not in tables:
    raise SystemExit(f"{spec}: no {mode!r} rows in {path.name} (modes: {', '.join(tables)})")
  table = tables[mode]
  target = envs.default_config(env).target_decision_dt
  first = record["train_config"].get("seed", 0)
  rows = []
  for s, r in enumerate(budget.check(table, target)["seeds"]):
    returns = table["eval_return"][s]
    returns = returns[np.isfinite(returns)]
    rows.append({"env": env, "tag": tag, "seed": first + s, "chunks_below": r["on_policy_chunks_below"],
                 "chunks_checked": r["chunks_checked"], "worst": r["on_policy_min"] / target,
                 "mean": r["on_policy_mean"] / target,
                 "return_last": float(returns[-last:].mean()) if len(returns) else float("nan")})
  return rows, record["train_config"]


def settings(config: dict) -> dict:
  """The training settings that can change a run, as its record holds them: the seed dropped, the
  buffer as much as it holds."""
  out = {k: v for k, v in config.items() if k != "seed"}
  if "buffer_size" in out and "total_env_steps" in out:
    out["buffer_size"] = min(out["buffer_size"], out["total_env_steps"])
  return out


def differences(pairs: list[tuple[str, str]], configs: dict[str, dict]) -> dict[str, dict[str, object]]:
  """Per setting present in both records of a pair, the pairs whose two values differ."""
  out: dict[str, dict[str, object]] = {}
  for a, b in pairs:
    ca, cb = settings(configs[a]), settings(configs[b])
    for key in sorted(set(ca) & set(cb)):
      if repr(ca[key]) != repr(cb[key]):
        out.setdefault(key, {})[f"{a} | {b}"] = [ca[key], cb[key]]
  return out


def main(args: Args) -> dict:
  if len(args.a) != len(args.b):
    raise SystemExit(f"--a has {len(args.a)} runs and --b {len(args.b)}: they pair by position")
  groups, configs = {"a": [], "b": []}, {}
  for spec_a, spec_b in zip(args.a, args.b):
    rows_a, configs[spec_a] = seed_runs(spec_a, args.mode, args.last_evals, args.results)
    rows_b, configs[spec_b] = seed_runs(spec_b, args.mode, args.last_evals, args.results)
    if [(r["env"], r["seed"]) for r in rows_a] != [(r["env"], r["seed"]) for r in rows_b]:
      raise SystemExit(f"{spec_a} and {spec_b} are not the same env and seeds")
    groups["a"] += rows_a
    groups["b"] += rows_b
  for label in groups:
    for r in groups[label]:
      print(f"{label}  {r['env']:8s} {r['tag']:24s} seed {r['seed']}: {r['chunks_below']:2d} of "
            f"{r['chunks_checked']} below, worst {r['worst']:.2f}·Δ, mean {r['mean']:.2f}·Δ, "
            f"last {args.last_evals} evals {r['return_last']:.0f}")
  below = {k: [r["chunks_below"] for r in g] for k, g in groups.items()}
  test = stats.mannwhitneyu(below["b"], below["a"], alternative="less")
  result = {"a": groups["a"], "b": groups["b"], "chunks_below": {
      "a_total": int(sum(below["a"])), "b_total": int(sum(below["b"])),
      "checked_a": int(sum(r["chunks_checked"] for r in groups["a"])),
      "checked_b": int(sum(r["chunks_checked"] for r in groups["b"])),
      "test": "Mann-Whitney U, one-sided (B fewer), per seed-run", "U": float(test.statistic),
      "U_max": len(below["a"]) * len(below["b"]), "p": float(test.pvalue)}, "returns": {}}
  c = result["chunks_below"]
  print(f"chunks below: A {c['a_total']} of {c['checked_a']}, B {c['b_total']} of {c['checked_b']}; "
        f"U = {c['U']:.0f} of {c['U_max']}, p = {c['p']:.3g} (one-sided, B fewer)")
  for env in dict.fromkeys(r["env"] for r in groups["a"] + groups["b"]):
    ra = [r["return_last"] for r in groups["a"] if r["env"] == env]
    rb = [r["return_last"] for r in groups["b"] if r["env"] == env]
    if not ra or not rb:
      continue
    t = stats.mannwhitneyu(rb, ra, alternative="two-sided")
    result["returns"][env] = {"a_mean": float(np.mean(ra)), "a_sd": float(np.std(ra, ddof=1)) if len(ra) > 1 else None,
                              "b_mean": float(np.mean(rb)), "b_sd": float(np.std(rb, ddof=1)) if len(rb) > 1 else None,
                              "n_a": len(ra), "n_b": len(rb), "test": "Mann-Whitney U, two-sided",
                              "U": float(t.statistic), "p": float(t.pvalue)}
    e = result["returns"][env]
    print(f"{env} return: A {e['a_mean']:.0f} ± {e['a_sd'] or 0:.0f} (n {len(ra)}), "
          f"B {e['b_mean']:.0f} ± {e['b_sd'] or 0:.0f} (n {len(rb)}); U = {e['U']:.0f}, p = {e['p']:.3g}")
  diff = differences(list(zip(args.a, args.b)), configs)
  result["differs"] = diff
  result["confounds"] = [k for k in diff if k not in args.varied]
  for key, values in diff.items():
    flag = "CONFOUND" if key in result["confounds"] else "varied"
    print(f"{flag}: {key}: " + "; ".join(f"{pair} = {v[0]} | {v[1]}" for pair, v in values.items()))
  write_json(args.results / f"compare_{args.name}.json", result)
  return result


if __name__ == "__main__":
  main(tyro.cli(Args))
