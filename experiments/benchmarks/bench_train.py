"""Training throughput: our SAC trainer against Brax's SAC and against the env alone.

For each env (``--envs``) and number of parallel environments N (``--num-envs``), on one device:

  ceiling      the env alone: a jitted ``lax.scan`` of ``jax.vmap(env.step)`` (``mdp`` mode) with
               uniform random actions drawn inside the loop; no policy, replay or learning.
  collect      our trainer's ``train_chunk`` with its update skipped (``env_steps`` below
               ``learning_starts``, so ``update``'s ``lax.cond`` takes the no-op branch): policy
               forward, observation normaliser, env step and replay insertion. Env steps/s and its
               share of the ceiling.
  ours         our trainer's ``train_chunk`` doing G gradient steps per iteration
               (``ctc_jax.make_train(TrainConfig.of(...), envs.make(env, mode="mdp"))``).
  brax         ``brax.training.agents.sac.train`` on the same ``mdp``-mode env (experiments/
               benchmarks/brax_adapter.py), the same N, batch size, networks and update-to-data ratio.

The work per iteration is fixed: one decision from each of the N envs, then G gradient steps of
``--batch-size`` transitions, G = round(``--utd`` · N) (default UTD 1/16: G = N/16) unless
``--updates-per-step`` fixes G for every N. UTD = G/N gradient steps per env step is then the same
for both trainers at each N. Both trainers use 2×256 ReLU actor and twin critics, Adam 3e-4,
γ = 0.99, τ = 0.005, observation normalisation and a replay of ``--buffer-size`` transitions.

Timing: every compiled program runs once untimed (compile, then one warm-up execution), then is
called repeatedly until ``--min-seconds`` of steady state (at least 2 calls) are timed. Ours is
compiled ahead of time (``jax.jit(...).lower().compile()``, compile seconds reported apart). Brax
runs ``1 + T`` epochs of ``--iters`` training steps each (T = the number of chunks timed for ours,
capped by ``--brax-max-epochs``); the first epoch (which includes Brax's compile) is dropped and
the steady state is the later epochs' own ``training/sps`` (wall time of the epoch, eval excluded).

One compiled ``train_chunk`` serves both ``collect`` and ``ours``: the config sets
``learning_starts`` = 2^30, collection is timed from a fresh state, then the state's ``env_steps``
counter is raised by 2^30 so the same program takes the update branch from then on. Rates are
counter differences (``TrainState.env_steps`` / ``grad_steps``) over wall time.

Each measurement runs in its own try/except: an error is recorded in the JSON (written after every
measurement) and the run goes on. Brax 0.14.2 needs ``jax.device_put_replicated``, which jax 0.10
removed; it is restored in this process only and the change is printed and recorded. Brax 0.14.2's
``wrap_env=False`` fails (UnboundLocalError: ``rng``), so Brax gets ``wrap_env_fn`` = an identity
(``brax_adapter.no_wrap``) instead; no Brax code is changed. Rates are means over the timed window;
``*_best`` fields (and the table's "fastest call" line) use the fastest timed call/epoch, which is
less sensitive to other jobs on a shared machine. The Brax mapping is spelled out in BRAX_MAPPING
(also written to the JSON).

    python experiments/benchmarks/bench_train.py                                  # GPU: N = 256 1024 4096
    python experiments/benchmarks/bench_train.py --envs hopper --num-envs 16 64   # CPU (default there too)
    python experiments/benchmarks/bench_train.py --envs ant --num-envs 4096 --min-seconds 10 --out /tmp/a.json
"""

from __future__ import annotations

import dataclasses
import gc
import json
import os
import platform
import sys
import time
import traceback
from typing import Literal, Optional

import jax

RESULTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results")
import envs  # noqa: E402
from envs.config import LINESEARCH_LOOPS  # noqa: E402
import brax_adapter  # noqa: E402
from bench_timing import LEARNING_STARTS_NEVER, Settings, measure_ceiling, measure_ours  # noqa: E402
from ctc_jax.cli import cli  # noqa: E402
MEASUREMENTS = ("ceiling", "ours", "brax")  # "ours" times collect-only and training


def _error(exc: BaseException) -> dict:
  return {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc(limit=20)}


def _fmt(x, pct=False):
  if x is None:
    return "—"
  if pct:
    return f"{100 * x:.0f}%"
  return f"{x:,.0f}" if x >= 100 else f"{x:.3g}"


def summarise(row: dict) -> dict:
  """Ratios from the mean rates, and (``*_best``) from the fastest call/epoch of each."""
  ratios = {}
  for suffix in ("", "_best"):
    get = lambda name, key="env_steps_per_s": (row.get(name) or {}).get(key + suffix)
    if get("ours") and get("brax"):
      ratios["ours_over_brax" + suffix] = get("ours") / get("brax")
    if get("collect") and get("ceiling"):
      ratios["collect_share_of_ceiling" + suffix] = get("collect") / get("ceiling")
    if get("ours") and get("ceiling"):
      ratios["train_share_of_ceiling" + suffix] = get("ours") / get("ceiling")
  return ratios


def print_table(result: dict):
  s = result["settings"]
  print(f"\n# training throughput on {result['device_kind']} ({result['platform']}), "
        f"batch {s['batch_size']}, UTD {s['utd_rule']}, replay {s['buffer_size']:,}, "
        f"{s['iters']} iterations per timed call"
        + (f"; ours: {s['num_seeds']} seeds vmapped, rates summed" if s.get("num_seeds", 1) > 1 else ""))
  print(f"{'env':6} {'N':>5} {'G':>4} {'ceiling':>10} {'collect':>10} {'%ceil':>6} {'ours env/s':>11} "
        f"{'ours grad/s':>11} {'brax env/s':>11} {'brax grad/s':>11} {'ours/brax':>9}")
  for r in result["rows"]:
    if "num_envs" not in r:
      print(f"{r['env']:6} error: {r.get('error', {}).get('error', '')[:300]}")
      continue
    q = r.get("ratios", {})
    for suffix, label in (("", ""), ("_best", "  fastest call")):
      val = lambda name, key="env_steps_per_s": (r.get(name) or {}).get(key + suffix)
      ratio = q.get("ours_over_brax" + suffix)
      first = (f"{r['env']:6} {r['num_envs']:>5} {r['updates_per_step']:>4}" if not suffix
               else f"{label:>17}")
      print(f"{first} {_fmt(val('ceiling')):>10} {_fmt(val('collect')):>10} "
            f"{_fmt(q.get('collect_share_of_ceiling' + suffix), True):>6} "
            f"{_fmt(val('ours')):>11} {_fmt(val('ours', 'grad_steps_per_s')):>11} "
            f"{_fmt(val('brax')):>11} {_fmt(val('brax', 'grad_steps_per_s')):>11} "
            f"{(f'{ratio:.2f}x' if ratio else '—'):>9}")
    for name in ("ceiling", "collect", "ours", "brax"):
      if r.get(name) and "error" in r[name]:
        print(f"    {name}: {r[name]['error'][:300]}")
  print("env/s = decisions (env steps, summed over the N envs) per second; grad/s = gradient steps "
        "per second (G per iteration of N env steps); %ceil = collect-only env/s as a share of the "
        "env-alone ceiling; ours/brax = ratio of env/s (= ratio of grad/s: same G/N). First line: "
        "means over the timed window; 'fastest call': each one's fastest timed call/epoch (less "
        "sensitive to other jobs on a shared machine).")


@dataclasses.dataclass(frozen=True)
class Args:
  envs: tuple[str, ...] = ("hopper", "ant")
  num_envs: Optional[tuple[int, ...]] = None
  """None: 256 1024 4096 on GPU/TPU, 16 64 on CPU."""
  cpu_small: bool = False
  """CPU-sized defaults on any platform: N = 16 64, 10 iterations, 2 s, replay 100k."""
  batch_size: int = 256
  utd: float = 1 / 16
  """Gradient steps per env step; G = max(1, round(utd*N))."""
  updates_per_step: Optional[int] = None
  """A fixed G for every N (overrides --utd)."""
  buffer_size: Optional[int] = None
  """Replay transitions; None: 1M (100k on CPU)."""
  iters: Optional[int] = None
  """Iterations per timed call and per Brax epoch; None: 20 (10 on CPU)."""
  min_seconds: Optional[float] = None
  """Steady-state seconds timed per measurement; None: 3 (2 on CPU)."""
  max_calls: int = 1000
  brax_max_epochs: int = 10
  """Cap on Brax's timed epochs."""
  brax_min_replay: Optional[int] = None
  """Brax min_replay_size; None: the batch size."""
  measure: tuple[Literal["ceiling", "ours", "brax"], ...] = MEASUREMENTS
  physics: Optional[str] = None
  """Physics profile of envs.make; None: the env's."""
  linesearch: Optional[Literal[LINESEARCH_LOOPS]] = None
  """MJX's line search (envs.mjx_linesearch); None: the env's default (auto)."""
  donate: bool = True
  """Donate state buffers to our jits (--no-donate: do not)."""
  seed: int = 0
  num_seeds: int = 1
  """Ours trains this many seeds vmapped in one program, its rates summed over them (no
  collect-only row then); Brax runs one seed, which is its rate per device for seeds run one after
  another, so ours/brax is the per-device ratio."""
  out: Optional[str] = None
  """JSON path; None: experiments/results/bench_train_<platform>.json."""


def main(argv=None):
  args = cli(Args, args=argv, description=__doc__)

  plat = jax.default_backend()
  small = args.cpu_small or plat == "cpu"
  num_envs = args.num_envs or ([16, 64] if small else [256, 1024, 4096])
  s = Settings(batch_size=args.batch_size, utd=args.utd, updates_per_step=args.updates_per_step,
               buffer_size=args.buffer_size or (100_000 if small else 1_000_000),
               iters=args.iters or (10 if small else 20),
               min_seconds=args.min_seconds if args.min_seconds is not None else (2.0 if small else 3.0),
               max_calls=args.max_calls, brax_max_epochs=args.brax_max_epochs,
               brax_min_replay=args.brax_min_replay, seed=args.seed, donate=args.donate,
               physics=args.physics, linesearch=args.linesearch,
               num_seeds=args.num_seeds)
  out = args.out or os.path.join(RESULTS, f"bench_train_{plat}.json")
  device = jax.devices()[0]
  patch = (brax_adapter.restore_device_put_replicated()
           + "; Brax gets wrap_env_fn=brax_adapter.no_wrap (identity) because its wrap_env=False path "
           "raises UnboundLocalError (rng) in brax 0.14.2; no Brax code changed"
           if "brax" in args.measure else "brax not run")
  import brax
  import mujoco

  utd_rule = (f"G = {s.updates_per_step} for every N" if s.updates_per_step
              else f"{s.utd:g} (G = max(1, round({s.utd:g}*N)) gradient steps per iteration of N env steps)")
  result = dict(
      device=str(device), device_kind=device.device_kind, platform=plat, host=platform.node(),
      cpu_count=os.cpu_count(), versions=dict(jax=jax.__version__, brax=brax.__version__,
                                               mujoco=mujoco.__version__, python=platform.python_version()),
      command=" ".join([os.path.basename(sys.argv[0])] + (argv if argv is not None else sys.argv[1:])),
      settings={**dataclasses.asdict(s), "utd_rule": utd_rule, "num_envs": num_envs, "envs": args.envs,
                "mode": "mdp", "learning_starts_trick": LEARNING_STARTS_NEVER},
      brax_patch=patch, brax_mapping=brax_adapter.BRAX_MAPPING, rows=[])
  print(f"device: {device} ({device.device_kind}); jax {jax.__version__}, brax {brax.__version__}")
  print(f"brax patch: {patch}")
  print(f"batch {s.batch_size}, UTD {utd_rule}, replay {s.buffer_size:,}, {s.iters} iterations per call, "
        f">= {s.min_seconds} s timed per measurement", flush=True)

  def save():
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out, "w") as f:
      json.dump(result, f, indent=1)

  for env_name in args.envs:
    overrides = {"physics": s.physics} if s.physics else {}
    if s.linesearch:
      overrides["linesearch"] = s.linesearch
    try:
      env = envs.make(env_name, mode="mdp", **overrides)
    except Exception as exc:  # noqa: BLE001
      result["rows"].append(dict(env=env_name, error=_error(exc)))
      save()
      continue
    for n in num_envs:
      row = dict(env=env_name, num_envs=n, updates_per_step=s.updates(n), batch_size=s.batch_size,
                 utd=s.updates(n) / n)
      result["rows"].append(row)
      timed_calls = 2
      for name in args.measure:
        t0 = time.perf_counter()
        print(f"[{env_name} N={n} G={s.updates(n)}] {name} ...", flush=True)
        try:
          if name == "ceiling":
            row["ceiling"] = measure_ceiling(env, n, s)
          elif name == "ours":
            timed_calls = measure_ours(env, n, s, row)
          else:
            row["brax"] = brax_adapter.measure_brax(env, n, s, timed_calls)
        except Exception as exc:  # noqa: BLE001
          for k in (("collect", "ours") if name == "ours" else (name,)):
            row.setdefault(k, _error(exc))
        wall = time.perf_counter() - t0
        keys = ("collect", "ours") if name == "ours" else (name,)
        for k in keys:
          if isinstance(row.get(k), dict):
            row[k]["measurement_wall_s"] = wall
            summary = row[k].get("error") or (
                f"{row[k]['env_steps_per_s']:,.0f} env steps/s"
                + (f", {row[k]['grad_steps_per_s']:,.0f} grad steps/s" if "grad_steps_per_s" in row[k] else ""))
            print(f"  {k}: {summary}  ({wall:.0f} s incl. compile)", flush=True)
        row["ratios"] = summarise(row)
        save()
        gc.collect()
      jax.clear_caches()
  print_table(result)
  print(f"\nwrote {out}")


if __name__ == "__main__":
  main()
