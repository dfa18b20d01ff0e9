"""Environment throughput: decisions/s and physics steps/s per env, physics profile and batch size.

Three variants are measured side by side on the same machine, model, batch and number of physics
steps (frame_skip per decision):

  fixed        ``jax.vmap(env.step)`` in ``mdp`` mode: every element at δ_ori (one shared model);
  per_element  ``jax.vmap(env.step)`` in ``ctc`` mode: each element draws its own δ every decision
               (the model's ``opt.timestep`` is a batched traced value);
  ceiling      a bare ``jax.vmap`` of ``frame_skip`` ``mjx.step`` calls on the same model, with
               the same random controls: no reward, observation, bookkeeping or auto-reset.

Actions are uniform in [-1, 1], drawn inside the compiled loop. Every case is compiled ahead of
time (in a thread pool, so compilations overlap on a many-core host), then timed one at a time.

    python experiments/benchmarks/bench_env.py               # CPU default: batches 1..256
    python experiments/benchmarks/bench_env.py --batch-sizes 256 4096 16384 --out experiments/results/bench_env_gpu.json
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import os
import platform
import time
from typing import Literal, Optional

import jax
import jax.numpy as jnp

import envs  # noqa: E402
from envs import mjx_linesearch, physics  # noqa: E402
from envs.config import BACKENDS, LINESEARCH_LOOPS  # noqa: E402
from mujoco import mjx  # noqa: E402  (after envs, which keeps MJX's "Failed to import warp" lines quiet)
from ctc_jax.cli import cli  # noqa: E402
from ctc_jax.collect import batched_step  # noqa: E402
from ctc_jax.run.pacing import timed  # noqa: E402

VARIANTS = ("fixed", "per_element", "ceiling")


@dataclasses.dataclass
class Case:
  env_name: str
  profile: str
  batch: int
  variant: str
  decisions: int  # decisions per timed call
  init: object = None  # compiled: key -> state
  run: object = None  # compiled: (state, key) -> state
  seconds_per_call: float = float("nan")
  first_call_seconds: float = float("nan")
  """The first execution, warm-up included (for ``warp``, Warp builds its kernels then)."""
  backend: str = "jax"
  linesearch: str = "auto"
  env_chunk: int = 0
  """Envs per vmapped step (ctc_jax.collect.batched_step; 0: the whole batch); fixed and
  per_element only."""

  @property
  def label(self) -> str:
    backend = "" if self.backend == "jax" else f"{self.backend}/"
    loop = "" if self.linesearch == "auto" else f"/ls={self.linesearch}"
    chunk = f"/chunk={self.env_chunk}" if self.env_chunk else ""
    return f"{self.env_name}/{backend}{self.profile}{loop}/B={self.batch}{chunk}/{self.variant}"


def _env_for(case: Case):
  mode = "mdp" if case.variant in ("fixed", "ceiling") else "ctc"
  return envs.make(case.env_name, mode=mode, physics=case.profile, backend=case.backend,
                   linesearch=case.linesearch)


def _random_actions(key, batch, size):
  return jax.random.uniform(key, (batch, size), minval=-1.0, maxval=1.0)


def build(case: Case) -> Case:
  """Lowers and compiles the case's init and timed loop (thread-safe: no shared mutable state)."""
  env = _env_for(case)
  keys_shape = jax.ShapeDtypeStruct((case.batch, 2), jnp.uint32)
  key_shape = jax.ShapeDtypeStruct((2,), jnp.uint32)

  if case.variant == "ceiling":
    model, frame_skip, nu = env.task.model, env.config.frame_skip, env.task.action_size

    def init(keys):
      return jax.vmap(env.reset)(keys).data

    def physics_only(data, ctrl):
      data = data.replace(ctrl=ctrl.astype(data.qpos.dtype))
      with (mjx_linesearch.use(env.config.linesearch),
            env.config.physics_precision()):
        return jax.lax.scan(lambda d, _: (mjx.step(model, d), None), data, None, length=frame_skip)[0]

    def run(data, key):
      def decision(data, key_t):
        return jax.vmap(physics_only)(data, _random_actions(key_t, case.batch, nu)), None
      return jax.lax.scan(decision, data, jax.random.split(key, case.decisions))[0]
  else:
    def init(keys):
      return jax.vmap(env.reset)(keys)

    step = batched_step(env, case.env_chunk)

    def run(state, key):
      def decision(state, key_t):
        return step(state, _random_actions(key_t, case.batch, env.action_size)), None
      return jax.lax.scan(decision, state, jax.random.split(key, case.decisions))[0]

  case.init = jax.jit(init).lower(keys_shape).compile()
  state_shape = jax.eval_shape(init, keys_shape)
  case.run = jax.jit(run).lower(state_shape, key_shape).compile()
  return case


def time_case(case: Case, min_seconds: float) -> Case:
  key = jax.random.PRNGKey(0)
  state = case.init(jax.random.split(key, case.batch))
  start = time.perf_counter()
  state = jax.block_until_ready(case.run(state, key))  # warm-up (first execution)
  case.first_call_seconds = time.perf_counter() - start
  calls, elapsed = 0, 0.0
  while not (elapsed >= min_seconds and calls >= 2):
    state, seconds = timed(case.run, state, jax.random.fold_in(key, calls))
    calls, elapsed = calls + 1, elapsed + seconds
  case.seconds_per_call = elapsed / calls
  blowups = getattr(state, "blowups", None)
  if blowups is not None and int(jnp.sum(blowups)):
    print(f"  note: {case.label}: {int(jnp.sum(blowups))} blow-up resets while timing", flush=True)
  del state
  return case


def result_row(case: Case) -> dict:
  cfg = envs.default_config(case.env_name)
  decisions_per_s = case.batch * case.decisions / case.seconds_per_call
  return dict(env=case.env_name, physics=case.profile, backend=case.backend, batch=case.batch,
              variant=case.variant,
              linesearch=mjx_linesearch.resolve(case.linesearch, jax.default_backend()),
              env_chunk=case.env_chunk, matmul_precision="highest",
              decisions_per_s=decisions_per_s, physics_steps_per_s=decisions_per_s * cfg.frame_skip,
              ms_per_decision=1e3 * case.seconds_per_call / case.decisions,
              first_call_seconds=case.first_call_seconds)


def _physics_label(row: dict) -> str:
  """The profile, prefixed by the backend unless it is MJX's own (rows from before the warp
  backend have no ``backend`` field), and followed by the line-search loop where the row has one."""
  backend = row.get("backend", "jax")
  label = row["physics"] if backend == "jax" else f"{backend}/{row['physics']}"
  label = f"{label}/ls={row['linesearch']}" if row.get("linesearch") else label
  # Committed GPU rows without one ran JAX's default (TF32) products.
  precision = row.get("matmul_precision", "highest")
  return label if precision == "highest" else f"{label}/mm={precision}"


def summarise(rows: list[dict]) -> list[dict]:
  """Per (env, backend, profile, batch): per-element overhead over fixed, and fixed as a share of
  the ceiling."""
  by_key = {}
  for r in rows:
    key = (r["env"], r.get("backend", "jax"), r["physics"], r.get("linesearch"), r["batch"], r.get("env_chunk", 0),
           r.get("matmul_precision", "highest"))
    by_key.setdefault(key, {})[r["variant"]] = r["decisions_per_s"]
  out = []
  for (env_name, backend, profile, loop, batch, chunk, mm), v in by_key.items():
    if {"fixed", "per_element", "ceiling"} <= v.keys():
      out.append(dict(env=env_name, physics=profile, backend=backend, linesearch=loop, batch=batch, env_chunk=chunk,
                      matmul_precision=mm,
                      per_element_overhead=v["fixed"] / v["per_element"] - 1.0,
                      fixed_share_of_ceiling=v["fixed"] / v["ceiling"],
                      per_element_share_of_ceiling=v["per_element"] / v["ceiling"]))
  return out


def print_tables(rows, summary, device):
  print(f"\n# env throughput on {device} (decisions/s; physics steps/s = decisions/s x frame_skip)")
  print(f"{'env':9} {'physics':16} {'batch':>6} {'fixed':>12} {'per-element':>12} {'ceiling':>12} "
        f"{'phys steps/s (fixed)':>21}")
  table = {}
  for r in rows:
    chunk = f"/{r['env_chunk']}" if r.get("env_chunk") else ""
    table.setdefault((r["env"], _physics_label(r), f"{r['batch']}{chunk}"), {})[r["variant"]] = r
  for (env_name, profile, batch), v in table.items():
    cell = lambda name: f"{v[name]['decisions_per_s']:12,.0f}" if name in v else f"{'-':>12}"
    steps = f"{v['fixed']['physics_steps_per_s']:21,.0f}" if "fixed" in v else f"{'-':>21}"
    print(f"{env_name:9} {profile:16} {batch:>6} {cell('fixed')} {cell('per_element')} {cell('ceiling')} {steps}")
  if summary:
    print(f"\n{'env':9} {'physics':16} {'batch':>6} {'per-element cost':>17} {'fixed/ceiling':>14} "
          f"{'per-elem/ceiling':>17}")
    for s in summary:
      print(f"{s['env']:9} {_physics_label(s):16} {s['batch']:6d} {100 * s['per_element_overhead']:16.1f}% "
            f"{100 * s['fixed_share_of_ceiling']:13.1f}% {100 * s['per_element_share_of_ceiling']:16.1f}%")


@dataclasses.dataclass(frozen=True)
class Args:
  envs: tuple[Literal[envs.ENV_NAMES], ...] = envs.ENV_NAMES
  physics: Optional[tuple[str, ...]] = None
  """Physics profiles; None: every profile the env has."""
  backends: tuple[Literal[BACKENDS], ...] = ("jax",)
  """MJX implementations (warp needs the optional warp-lang)."""
  linesearch: tuple[Literal[LINESEARCH_LOOPS], ...] = ("auto",)
  """MJX's line-search loops to run (envs.mjx_linesearch); each is a case of its own."""
  batch_sizes: tuple[int, ...] = (1, 4, 16, 64, 256)
  env_chunks: tuple[int, ...] = (0,)
  """Envs per vmapped step (ImplConfig.env_chunk; 0: the whole batch), each a case of its own for
  the fixed and per_element variants of every batch it divides and is smaller than."""
  variants: tuple[Literal["fixed", "per_element", "ceiling"], ...] = VARIANTS
  decisions: int = 20
  """Decisions per timed call."""
  min_seconds: float = 1.0
  """Time each case at least this long."""
  compile_workers: int = min(16, os.cpu_count() or 1)
  out: Optional[str] = None
  """JSON path; None: experiments/results/bench_env_<platform>.json."""


def main(argv=None):
  args = cli(Args, args=argv, description=__doc__)
  for b in args.batch_sizes:
    if b < 1:
      raise SystemExit(f"bench_env.py: error: batch sizes must be >= 1, got {b}")
  for c in args.env_chunks:
    if c < 0:
      raise SystemExit(f"bench_env.py: error: env chunks must be >= 0, got {c}")
  for env_name in args.envs:
    for profile in args.physics or []:
      physics.get(env_name, profile)  # unknown profile: clear error before compiling
  for backend in args.backends:
    try:
      envs.make_config(args.envs[0], backend=backend)  # e.g. warp not installed
    except ValueError as e:
      raise SystemExit(f"bench_env.py: error: {e}") from None

  device = jax.devices()[0]
  device_name = f"{device.platform}:{getattr(device, 'device_kind', '?')}"
  if device.platform == "cpu":
    device_name += f" ({os.cpu_count()} cores, {platform.processor() or platform.machine()})"
  cases = [Case(e, prof, b, v, args.decisions, backend=backend, linesearch=loop, env_chunk=c)
           for backend in args.backends for loop in args.linesearch
           for e in args.envs for prof in (args.physics or sorted(physics.PROFILES[e]))
           for b in args.batch_sizes for c in args.env_chunks for v in args.variants
           if c == 0 or (v != "ceiling" and c < b and b % c == 0)]
  print(f"{len(cases)} cases on {device_name}; compiling with {args.compile_workers} workers", flush=True)

  start = time.perf_counter()
  with concurrent.futures.ThreadPoolExecutor(args.compile_workers) as pool:
    for done in concurrent.futures.as_completed([pool.submit(build, c) for c in cases]):
      done.result()
  compile_seconds = time.perf_counter() - start
  print(f"compiled in {compile_seconds:.0f} s", flush=True)

  rows = []
  for case in cases:
    row = result_row(time_case(case, args.min_seconds))
    case.init = case.run = None  # free the executables' buffers as we go
    rows.append(row)
    print(f"  {case.label:40} {row['decisions_per_s']:14,.0f} decisions/s", flush=True)
  summary = summarise(rows)
  print_tables(rows, summary, device_name)

  results = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results")
  out = args.out or os.path.join(results, f"bench_env_{device.platform}.json")
  os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
  with open(out, "w") as f:
    json.dump(dict(device=device_name, jax=jax.__version__, decisions_per_call=args.decisions,
                   compile_seconds=compile_seconds, rows=rows, summary=summary), f, indent=1)
  print(f"\nwrote {out}")


if __name__ == "__main__":
  main()
