"""Trains one env in several modes, several seeds at once, and writes the raw curves of Figs. 2-5.

Each mode is one ``train.py`` run (``ctc_jax.run.runner``: vmapped seeds, paced calls, evaluation,
checkpoints, Ctrl-C, ``--max-minutes``) in ``<log-dir>/<env>-<tag>-<mode>``; every mode gets the
same options, so the same budget of decisions. After each mode, its run directory is turned into
the committed files under ``--out`` (default experiments/results/):

  curves_<env>_<tag>.csv             one row per (mode, seed, chunk): COLUMNS; ``seed`` is the index
                                     within the run (its PRNG seed: train_config.seed + index)
  policy_<env>_<mode>_<tag>.msgpack  normaliser + actor of every seed at the last evaluation (Figs. 3, 5),
                                     or at the run's end where that was not evaluated (the run record's
                                     policy_env_steps says which)
  run_<env>_<tag>.json               settings, machine, compile and wall times, chunks done per mode

The run directories keep everything as it is logged, so a run that is killed loses nothing it had;
``--collect-only`` rewrites the three files from them. Modes with no run directory here keep their
committed rows and run records, so modes trained in different calls or on different machines
are collected one at a time.

    python experiments/paper/train_modes.py --env hopper --num-seeds 3 --num-envs 256 --total-env-steps 1000000 \
        --iterations-per-chunk 80 --updates-per-step 32 --eval-every-env-steps 102400 --tag gpu
    python experiments/paper/train_modes.py --env hopper --preset cpu --num-seeds 2 --tag cpu   # the CPU scale
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import pathlib
import platform
import sys
from typing import Literal

import flax.serialization
import jax
import tyro

from ctc_jax import cli as train  # noqa: E402
from ctc_jax.run import setup as run_setup  # noqa: E402
from ctc_jax.cli import cli  # noqa: E402
from ctc_jax.run.logger import CONFIG_FILE, read_metrics, write_atomic, write_json  # noqa: E402
from ctc_jax.run.runner import run  # noqa: E402
from ctc_jax.saved import POLICY_FILE, with_seed_axis  # noqa: E402
from envs.config import MODES  # noqa: E402

RESULTS = pathlib.Path(__file__).resolve().parent.parent / "results"
Mode = Literal[MODES]

COLUMNS = ("mode", "seed", "chunk", "env_steps", "grad_steps", "sim_seconds", "wall_seconds",
           "episode_return", "episode_decisions", "episode_seconds", "episode_decision_dt", "lam",
           "alpha", "entropy", "blowups", "eval_return", "eval_decisions", "eval_seconds",
           "eval_decision_dt", "decision_dt", "policy_penalty", "pooled_decision_dt", "dual_penalty",
           "episode_pooled_decision_dt", "eval_pooled_decision_dt", "eval_rule_decision_dt_expected",
           "eval_rule_decision_dt_tanh_mean", "deterministic_decision_dt", "deterministic_episode_return",
           "deterministic_episode_decision_dt", "eval_guard_share", "policy_decision_dt",
           "train_guard_share", "process_seconds")
"""``decision_dt``: mean decision time of the decisions collected in the chunk (on-policy,
decision-weighted); ``pooled_decision_dt``: the dual window's mean (what ``collected`` feeds the
dual); ``dual_penalty``: the mean n·δ/Δ − 1 the dual saw; ``policy_penalty``: the same for δ sampled
on replay states (Eq. 14's estimate); ``episode_*``: means over the episodes that finished in the
chunk (``episode_decision_dt`` is Eq. 7's per-episode ratio, ``episode_pooled_decision_dt`` their
Σ seconds / Σ decisions); ``eval_*``: the deployed policy's evaluation after the chunk (empty where
none ran); ``eval_rule_decision_dt_*``: the decision time each deterministic time rule picks on the
states the evaluation visited; ``eval_guard_share``: the share of deployed decisions the budget
guard lengthened; ``policy_decision_dt`` / ``train_guard_share``: the sampled decisions' mean before the
training guard (``train_budget_guard``, set by ``--recipe``; what the dual sees) and the share it lengthened; ``wall_seconds``: the training loop's time up to the chunk's end;
``process_seconds``: the time since the process started (imports, compiles and evaluations included)
at the chunk's end."""


@dataclasses.dataclass(frozen=True)
class Args:
  options: tyro.conf.OmitArgPrefixes[train.Args] = dataclasses.field(default_factory=train.Args)
  """Everything train.py takes (its --mode, --run-name and --resume are set here per mode)."""
  modes: tuple[Mode, ...] = ("mdp", "ctc", "constrained")
  tag: str = "gpu"
  """Names the committed files and the run directories."""
  out: pathlib.Path = RESULTS
  collect_only: bool = False
  """Train nothing: rewrite the committed files from the run directories already there."""


def parse(argv=None) -> Args:
  """tyro over ``Args``; ``--preset`` and ``--recipe`` give train.py's named defaults."""
  argv = sys.argv[1:] if argv is None else list(argv)
  named = train.named_defaults(argv)  # --preset's scale and --recipe's method
  default = Args(options=named) if named is not None else None
  args = cli(Args, args=argv, default=default, description=__doc__)
  if args.options.resume is not None or args.options.run.run_name is not None:
    raise ValueError("train_modes.py names each mode's run itself: drop --resume / --run-name")
  return args


def run_dir(args: Args, mode: str) -> pathlib.Path:
  return pathlib.Path(args.options.run.log_dir) / f"{args.options.env}-{args.tag}-{mode}"


def curve_rows(mode: str, records: dict, steps_per_chunk: int, first_seed: int) -> list[dict]:
  """One CSV row per (seed, chunk) of a run's records, with the evaluation after the chunk."""
  evals = {(r["env_steps"], r.get("seed", first_seed)): r for r in records["eval"]}
  rows, wall = [], {}
  for r in records["train"]:
    seed = r.get("seed", first_seed)
    wall[seed] = wall.get(seed, 0.0) + (r.get("chunk_seconds") or 0.0)
    row = {**{k: v for k, v in r.items() if k in COLUMNS},
           **{k: v for k, v in evals.get((r["env_steps"], seed), {}).items() if k in COLUMNS}}
    rows.append({**row, "mode": mode, "seed": seed - first_seed,
                 "chunk": math.ceil(r["env_steps"] / steps_per_chunk) - 1, "wall_seconds": round(wall[seed], 3)})
  return sorted(rows, key=lambda row: (row["seed"], row["chunk"]))


def mode_record(directory: pathlib.Path, config) -> dict:
  """Compile and loop seconds, chunks done and planned, whether the run stopped early, and the
  device it trained on (modes of one tag can come from different machines)."""
  records = read_metrics(directory, kinds=("train", "event"))
  derived = json.loads((directory / CONFIG_FILE).read_text())["derived"]
  train_rows = [r for r in records["train"] if r.get("seed", config.seed) == config.seed]
  events = records["event"]
  compiled = [e["compile_seconds"] for e in events if e.get("event") == "compiled"]
  end = next((e for e in reversed(events) if e.get("event") in
              ("finished", "interrupted", "time budget reached", "error")), {})
  last = end.get("event", "running")
  return {"compile_seconds": compiled[-1] if compiled else None,
          "train_seconds": sum(r.get("chunk_seconds") or 0.0 for r in train_rows),
          "chunks_done": len(train_rows), "chunks_planned": config.num_chunks,
          "stopped_early": last != "finished", "ended": last, "run_dir": str(directory),
          "device": f"{derived['backend']}:{derived['device_kind']}",
          **({"policy_env_steps": end["policy_env_steps"]} if "policy_env_steps" in end else {})}


def trained_on(args: Args) -> dict:
  """device and jax of the machines the runs trained on (their config.json, so a --collect-only
  elsewhere names the right ones; joined by " + " where the modes differ), and the host: this
  machine where it trained them, else left out."""
  here = jax.devices()[0]
  found = {}
  for mode in args.modes:
    path = run_dir(args, mode) / CONFIG_FILE
    if path.exists():
      derived = json.loads(path.read_text())["derived"]
      found.setdefault(f"{derived['backend']}:{derived['device_kind']}", derived["jax"])
  found = found or {f"{here.platform}:{here.device_kind}": jax.__version__}
  here_only = list(found) == [f"{here.platform}:{here.device_kind}"]
  return {"device": " + ".join(found), "jax": " + ".join(dict.fromkeys(found.values())),
          **({"host": f"{platform.machine()}, {os.cpu_count()} CPUs"} if here_only else {})}


def _kept(curves: pathlib.Path, record: pathlib.Path, collected: set) -> tuple[list[dict], dict]:
  """The rows and run records already committed for modes not collected now (so collecting one
  mode on another day keeps the others'): (CSV rows as written, the old run record or {})."""
  rows = list(csv.DictReader(io.StringIO(curves.read_text()))) if curves.exists() else []
  old = json.loads(record.read_text()) if record.exists() else {}
  old["modes"] = {m: r for m, r in old.get("modes", {}).items() if m not in collected}
  kept = [{k: v for k, v in r.items() if k in COLUMNS} for r in rows
          if r["mode"] not in collected and r["mode"] in old["modes"]]
  return kept, old


def _joined(*values: str) -> str:
  return " + ".join(dict.fromkeys(part for v in values if v for part in v.split(" + ")))


def collect(args: Args) -> None:
  """The committed files from the run directories of the modes that have one; the committed
  rows and records of the other modes are kept (their machine joins ``device`` where it differs)."""
  args.out.mkdir(parents=True, exist_ok=True)
  cfg = args.options.train
  flat = {**{k: v for k, v in dataclasses.asdict(args.options).items() if k not in ("train", "run", "mode")},
          **dataclasses.asdict(args.options.run), **cfg.flat(), "seeds": args.options.num_seeds,
          "modes": list(args.modes), "tag": args.tag}  # "modes" says which ran
  info = {"env": args.options.env, **trained_on(args), "args": flat, "train_config": cfg.flat(), "modes": {}}
  curves = args.out / f"curves_{args.options.env}_{args.tag}.csv"
  record = args.out / f"run_{args.options.env}_{args.tag}.json"
  collected = {mode for mode in args.modes if (run_dir(args, mode) / CONFIG_FILE).exists()}
  rows, old = _kept(curves, record, collected)
  if old["modes"]:
    info["modes"].update(old["modes"])
    info.update(device=_joined(old.get("device"), info["device"]), jax=_joined(old.get("jax"), info["jax"]))
    info["kept_modes"] = sorted(old["modes"])
  for mode in args.modes:
    directory = run_dir(args, mode)
    if mode not in collected:
      continue
    rows += curve_rows(mode, read_metrics(directory), cfg.num_envs * cfg.iterations_per_chunk, cfg.seed)
    info["modes"][mode] = mode_record(directory, cfg)
    if (directory / POLICY_FILE).exists():
      policy = flax.serialization.msgpack_restore((directory / POLICY_FILE).read_bytes())
      policy = with_seed_axis(policy, args.options.num_seeds)  # the committed policies always have one
      write_atomic(args.out / f"policy_{args.options.env}_{mode}_{args.tag}.msgpack",
                   flax.serialization.msgpack_serialize(policy))
  table = io.StringIO(newline="")
  writer = csv.DictWriter(table, COLUMNS)
  writer.writeheader()
  writer.writerows(rows)
  write_atomic(curves, table.getvalue())
  write_json(record, info)
  print(f"wrote {curves}", flush=True)


def main(argv=None) -> int:
  try:
    args = parse(argv)
    setups = {} if args.collect_only else {
        mode: run_setup.prepare(dataclasses.replace(args.options, mode=mode, run=dataclasses.replace(
            args.options.run, run_name=run_dir(args, mode).name)))
        for mode in args.modes}  # every mode's options are checked before anything compiles
  except ValueError as e:
    print(f"train_modes.py: error: {e}", file=sys.stderr)
    return 2
  code = 0
  for mode, setup in setups.items():
    print(f"[{args.options.env}/{mode}] run dir: {setup.run_dir}", flush=True)
    code = run(setup)
    collect(args)
    if code != 0:  # Ctrl-C: the modes after this one do not start
      return code
  if args.collect_only:
    collect(args)
  return code


if __name__ == "__main__":
  sys.exit(main())
