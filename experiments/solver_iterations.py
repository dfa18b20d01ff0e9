"""How many iterations MJX's constraint solver runs per physics step, per element and per batch.

Why: under ``vmap`` a ``while_loop`` runs until its slowest element is done, and a ``scan`` runs
its full length, so the work of one batched solve is set by these counts. This counts, for an env
and physics profile, over random-action decisions from the env's own resets (float32):

* Newton iterations per solve (``solver.solve``'s ``while_loop``): per element, and the batch's
  maximum (what the batched loop runs), with the share that reach the ``iterations`` cap;
* line-search iterations per Newton iteration (``envs.mjx_linesearch``'s ``while`` loop, which runs
  the same iterates as MJX's scan and stops where its condition does): per element, the batch's
  maximum, the share at the ``ls_iterations`` cap, and of those how many end without lowering the
  cost (so the Newton iterate does not move);
* line-search bodies per batched solve: MJX's ``scan`` computes ``ls_iterations`` of them in every
  Newton iteration the batch runs, ``while`` the batch's maximum in each.

Counts are platform-independent up to float32 round-off (the same programs), so a CPU count says
how much work a GPU's loops do, not how long it takes there. Counting uses host callbacks, so this
is not a timing. Usage:

  python experiments/solver_iterations.py --envs hopper walker2d ant --batch-sizes 16 256 \
      --out experiments/results/solver_iterations_cpu.json
"""

from __future__ import annotations

import contextlib
import dataclasses
import pathlib
import time
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

import envs  # noqa: E402
from ctc_jax.cli import cli  # noqa: E402
from ctc_jax.run.logger import write_json  # noqa: E402
from envs import mjx_linesearch  # noqa: E402
from mujoco.mjx._src import solver  # noqa: E402  (after envs: no warp import lines)

# pylint: disable=protected-access  (counts MJX's own loops)


@dataclasses.dataclass(frozen=True)
class Args:
  envs: tuple[str, ...] = ("hopper", "walker2d", "ant")
  batch_sizes: tuple[int, ...] = (16, 256)
  decisions: int = 20
  """Decisions per element, each ``frame_skip`` RK4 steps of 4 solves."""
  warmup: int = 20
  """Random-action decisions run before counting, so the envs are in contact."""
  physics: str = "exact"
  linesearch: Literal["while", "while_active", "closed_form"] = "while"
  """The loop counted (envs/mjx_linesearch.py). Under ``while_active`` the searches of elements
  whose Newton loop has finished count 0, so the ``while`` bodies are what that loop runs. Under
  ``closed_form`` there is no line-search loop: only the Newton iterations are counted."""
  seed: int = 0
  out: pathlib.Path | None = None


class Events:
  """The counts, in the order the host callbacks arrive: for each batched solve, one group of
  ``batch`` line-search records per Newton iteration the batch runs, then ``batch`` Newton records.
  Under ``vmap`` a callback is called once per element, element by element; the callbacks are
  ordered, or XLA's CPU runtime may run them out of order."""

  def __init__(self):
    self.items: list[tuple[str, tuple]] = []

  def newton(self, niter):
    self.items.append(("newton", (int(niter),)))

  def linesearch(self, count, improved, active=True):
    self.items.append(("ls", (int(count), bool(improved), bool(active))))


@contextlib.contextmanager
def counting(events: Events):
  """While tracing inside: MJX's Newton loop reports its iteration count, and the ``while``
  line search its count, whether it lowered the cost, and whether its element's Newton loop was
  still running (under ``vmap`` the batched loop runs its body for every element until all are
  done and drops what the finished ones compute; the condition is solver.solve's, evaluated on the
  iterate the body starts from). Same iterates as without."""
  mjx_linesearch.install()  # first, or its install while tracing would replace `search` below
  stock_while, stock_ls, stock_search = jax.lax.while_loop, mjx_linesearch._while_loop, solver._linesearch
  active = []  # the element's Newton condition, set at the start of each Newton body (traced)

  def search(m, d, ctx):
    active.append(mjx_linesearch.solver_running(m, d, ctx))
    try:
      return stock_search(m, d, ctx)
    finally:
      active.pop()

  def newton_loop(cond, body, init):
    out = stock_while(cond, body, init)
    if isinstance(init, solver.Context):
      jax.debug.callback(events.newton, out.solver_niter, ordered=True)
    return out

  def ls_loop(cond_fun, body_fun, init_val, max_iter):
    val, count = mjx_linesearch.counted_while_loop(cond_fun, body_fun, init_val, max_iter)
    # one end of the initial bracket is the point α = 0 (solver._linesearch)
    p0_cost = jnp.where(init_val.lo.alpha == 0, init_val.lo.cost, init_val.hi.cost)
    jax.debug.callback(events.linesearch, count, (val.lo.cost < p0_cost) | (val.hi.cost < p0_cost),
                       active[-1], ordered=True)
    return val

  jax.lax.while_loop, mjx_linesearch._while_loop, solver._linesearch = newton_loop, ls_loop, search
  try:
    yield
  finally:
    jax.lax.while_loop, mjx_linesearch._while_loop, solver._linesearch = stock_while, stock_ls, stock_search


def solves(events: Events, batch: int) -> list[dict]:
  """Per batched solve: Newton counts (batch,); line-search counts, improvements and whether the
  element's Newton loop was running (iters, batch)."""
  out, ls = [], []
  items = events.items
  i = 0
  while i < len(items):
    kind = items[i][0]
    group = [v for _, v in items[i:i + batch]]
    if len(group) != batch or any(k != kind for k, _ in items[i:i + batch]):
      raise RuntimeError(f"unexpected callback order at record {i}: expected {batch} {kind!r} records")
    i += batch
    if kind == "ls":
      ls.append(group)
    else:
      out.append({"newton": np.array([g[0] for g in group]),
                  "ls": np.array([[g[0] for g in it] for it in ls]).reshape(-1, batch),
                  "improved": np.array([[g[1] for g in it] for it in ls]).reshape(-1, batch),
                  "running": np.array([[g[2] for g in it] for it in ls]).reshape(-1, batch)})
      ls = []
  return out


def summarise(records: list[dict], batch: int, iterations: int, ls_iterations: int) -> dict:
  newton = np.concatenate([r["newton"] for r in records])
  newton_batch = np.array([r["newton"].max() for r in records])
  counts = {
      "batch": batch, "batched_solves": len(records),
      "newton_per_element": {"median": float(np.median(newton)), "p99": float(np.percentile(newton, 99)),
                             "max": int(newton.max()), "share_at_cap": float((newton >= iterations).mean())},
      "newton_per_batch": {"mean": float(newton_batch.mean()), "max": int(newton_batch.max()),
                           "share_at_cap": float((newton_batch >= iterations).mean())},
  }
  if not any(r["ls"].size for r in records):  # closed_form: no line-search loop to count
    return counts
  ls = np.concatenate([r["ls"].ravel() for r in records])
  improved = np.concatenate([r["improved"].ravel() for r in records])
  ls_batch = np.concatenate([r["ls"].max(axis=1) for r in records])
  bodies_while = np.array([r["ls"].max(axis=1).sum() for r in records])
  bodies_scan = ls_iterations * np.array([r["ls"].shape[0] for r in records])
  running = np.concatenate([r["running"].ravel() for r in records])
  # what a line search that ends at once for finished elements would leave the batch to run
  ls_batch_running = np.concatenate([np.where(r["running"], r["ls"], 0).max(axis=1) for r in records])
  at_cap = ls >= ls_iterations
  return counts | {
      "ls_per_element": {"mean": float(ls.mean()), "p99": float(np.percentile(ls, 99)),
                         "share_at_cap": float(at_cap.mean()),
                         "share_of_capped_without_improvement": float((~improved[at_cap]).mean())
                         if at_cap.any() else None},
      "ls_of_finished_elements": {"share": float((~running).mean()),
                                  "mean": float(ls[~running].mean()) if (~running).any() else None,
                                  "share_of_capped": float((~running[at_cap]).mean()) if at_cap.any() else None},
      "ls_per_batch": {"mean": float(ls_batch.mean()), "share_at_cap": float((ls_batch >= ls_iterations).mean()),
                       "mean_running_only": float(ls_batch_running.mean())},
      "ls_bodies_per_solve": {"scan": float(bodies_scan.mean()), "while": float(bodies_while.mean()),
                              "scan_over_while": float(bodies_scan.sum() / bodies_while.sum()),
                              "while_running_only": float(ls_batch_running.sum() / len(records))},
  }


def count(env_name: str, batch: int, args: Args) -> dict:
  env = envs.make(env_name, mode="constrained", physics=args.physics, linesearch=args.linesearch)
  opt = env.task.mj_model.opt
  key_reset, key_warm, key_count = jax.random.split(jax.random.PRNGKey(args.seed), 3)
  state = jax.jit(jax.vmap(env.reset))(jax.random.split(key_reset, batch))

  def rollout(state, key, decisions):
    def one(s, k):
      action = jax.random.uniform(k, (batch, env.action_size), minval=-1.0, maxval=1.0)
      return jax.vmap(env.step)(s, action), None
    return jax.lax.scan(one, state, jax.random.split(key, decisions))[0]

  state = jax.jit(rollout, static_argnums=2)(state, key_warm, args.warmup)
  events = Events()
  with counting(events):
    # a new function, so that jit traces it afresh (with the counting loops) rather than reusing
    # the warm-up's trace
    counted = jax.jit(lambda s, k: rollout(s, k, args.decisions)).lower(state, key_count).compile()
  t0 = time.perf_counter()
  jax.block_until_ready(counted(state, key_count))
  jax.effects_barrier()
  records = solves(events, batch)
  summary = summarise(records, batch, int(opt.iterations), int(opt.ls_iterations))
  summary.update(env=env_name, physics=args.physics, linesearch=args.linesearch, decisions=args.decisions, warmup=args.warmup,
                 iterations=int(opt.iterations), ls_iterations=int(opt.ls_iterations),
                 seconds=time.perf_counter() - t0)
  return summary


def main(args: Args) -> dict:
  rows = []
  for env_name in args.envs:
    for batch in args.batch_sizes:
      row = count(env_name, batch, args)
      rows.append(row)
      newton = (f"{env_name:9s} batch {batch:4d}: Newton per element median {row['newton_per_element']['median']:.0f}"
                f" max {row['newton_per_element']['max']} (cap {row['iterations']}), per batch mean"
                f" {row['newton_per_batch']['mean']:.1f} max {row['newton_per_batch']['max']}")
      if "ls_per_element" not in row:
        print(newton + " (no line-search loop)", flush=True)
      else:
        print(newton + ";"
            f" line search per element mean {row['ls_per_element']['mean']:.1f}, at cap"
            f" {100 * row['ls_per_element']['share_at_cap']:.1f} % (of those without improvement"
            f" {100 * (row['ls_per_element']['share_of_capped_without_improvement'] or 0):.0f} %),"
            f" per batch mean {row['ls_per_batch']['mean']:.1f} ({row['ls_per_batch']['mean_running_only']:.1f}"
            f" over elements whose Newton loop still runs);"
            f" bodies per solve scan {row['ls_bodies_per_solve']['scan']:.0f} /"
            f" while {row['ls_bodies_per_solve']['while']:.0f}"
            f" = {row['ls_bodies_per_solve']['scan_over_while']:.2f}x", flush=True)
      if args.out is not None:
        write_json(args.out, {"platform": jax.default_backend(), "args": dataclasses.asdict(args) | {
            "out": str(args.out)}, "rows": rows})
  return {"rows": rows}


if __name__ == "__main__":
  main(cli(Args))
