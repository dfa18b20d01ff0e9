"""Kernels per call on a GPU, counted on a machine without one.

On a GPU our env step and our learner are launch-bound: their kernels are small, so a call's time
follows how many kernels it launches, and how often a loop whose length depends on the data makes
the host wait for its condition (a device-to-host copy per iteration). Both counts can be read
from the program XLA builds for the card, and XLA builds that program without the card: each
program here is compiled for a compile-only NVIDIA H100 (XLA's device-less compilation, through
jax-cuda12-plugin's compiler; no driver, no card), and its optimised HLO is walked loop by loop.

- ``--envs name:physics:linesearch`` (at ``--batch``): ``jax.vmap(env.step)`` in ``ctc`` mode, as
  ``bench_env.py``'s ``per_element`` case times it. Per decision: ``frame_skip`` physics steps
  (a loop of known length), each with the RK4 integrator's 4 calls of MJX's constraint solver, whose
  Newton loop is the data-dependent one. Its length per batched solve comes from
  ``solver_iterations.py``'s committed CPU counts (``--iterations``, float32; the counts do not
  depend on the platform beyond round-off); MJX's ``scan`` line search is a loop of known length
  inside it, ``closed_form`` has none.
- ``--learner``: ``bench_learner.py``'s programs (``ours``, its variants, ``brax``): kernels per
  gradient step (the body of the loop over the G steps) and per call outside that loop.

With ``--calibrate`` (measured decisions/s of some of the env programs on that card, e.g. from
``bench_env_gpu_h100_ant.json``) the env programs' time per batched decision is fitted as
``a·kernels + b·host waits`` (least squares, through the origin) and every env program gets a
predicted rate, and a range: its kernels at the least and the most time per kernel that any
program measured (``--calibrate`` and ``--check``) shows. Kernels differ in size, so the range is
the honest form. That is a prediction from counts, not a timing.

Needs the CUDA plugin matching the installed jax (not the CUDA libraries); CI does not:

    pip install "jax-cuda12-plugin==$(python -c 'import jax; print(jax.__version__)')" \\
                "jax-cuda12-pjrt==$(python -c 'import jax; print(jax.__version__)')"
    JAX_PLATFORMS=cpu python experiments/gpu_kernels.py --envs ant:exact:scan ant:fast:scan \\
        ant:exact:closed_form --calibrate ant:exact:scan=1212 ant:fast:scan=11260 --learner ours brax
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
import pathlib
import re
import time
from typing import Optional

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))

# XLA's description of the card the programs are compiled for: an H100 SXM 80 GB's published
# figures (132 SMs, compute capability 9.0, 80 GB HBM3), CUDA 12.8 and cuDNN 9.7 runtime versions.
H100 = """
gpu_device_info {
  threads_per_block_limit: 1024 threads_per_warp: 32 shared_memory_per_block: 49152
  shared_memory_per_core: 233472 threads_per_core_limit: 2048 core_count: 132 fpus_per_core: 128
  block_dim_limit_x: 2147483647 block_dim_limit_y: 65535 block_dim_limit_z: 65535
  memory_bandwidth: 3352320000000 l2_cache_size: 52428800 clock_rate_ghz: 1.98
  device_memory_size: 84929347584 shared_memory_per_block_optin: 232448
  cuda_compute_capability { major: 9 } registers_per_core_limit: 65536 registers_per_block_limit: 65536
}
platform_name: "CUDA" dnn_version_info { major: 9 minor: 7 } runtime_version { major: 12 minor: 8 }
device_description_str: "NVIDIA H100 80GB HBM3"
"""

# Instructions that launch nothing: tuples, views, constants and control flow (whose bodies count).
FREE = {"parameter", "get-tuple-element", "tuple", "bitcast", "constant", "after-all", "partition-id",
        "replica-id", "add-dependency", "opt-barrier", "while", "call", "conditional"}


@dataclasses.dataclass
class Loop:
  """One ``while`` of an optimised HLO module: its kernels per iteration (body and condition),
  its known trip count (None: data-dependent) and its op name (where in the jax program it is)."""
  body: collections.Counter
  cond: int
  trip: Optional[int]
  name: str
  loops: list["Loop"]


def _computations(text: str) -> dict[str, list[str]]:
  """{computation name: its instruction lines}; the entry computation also as ``__entry__``."""
  out, current = {}, None
  for line in text.splitlines():
    header = re.match(r"^(ENTRY )?%?([\w.\-]+) .*\{\s*$", line)
    if header:
      current = out[header.group(2)] = []
      if header.group(1):
        out["__entry__"] = current
    elif line.startswith("}"):
      current = None
    elif current is not None and " = " in line:
      current.append(line.strip())
  return out


def _opcode(line: str) -> str:
  found = re.search(r"\s([a-z][\w\-]*)\(", line.split(" = ", 1)[1])
  return found.group(1) if found else "?"


def _walk(comps: dict, name: str) -> tuple[collections.Counter, list[Loop]]:
  """Kernels of computation ``name`` (called computations folded in) and the loops it runs."""
  kernels, loops = collections.Counter(), []
  for line in comps[name]:
    op = _opcode(line)
    if op == "while":
      body, inner = _walk(comps, re.search(r"body=%?([\w.\-]+)", line).group(1))
      cond, _ = _walk(comps, re.search(r"condition=%?([\w.\-]+)", line).group(1))
      trip = re.search(r'known_trip_count":\{"n":"(\d+)"', line)
      where = re.search(r'op_name="([^"]*)"', line)
      loops.append(Loop(body, sum(cond.values()), int(trip.group(1)) if trip else None,
                        where.group(1) if where else "", inner))
    elif op == "call":
      sub, inner = _walk(comps, re.search(r"to_apply=%?([\w.\-]+)", line).group(1))
      kernels.update(sub)
      loops.extend(inner)
    elif op == "conditional":  # one branch runs: counted as the largest (an upper bound)
      targets = re.findall(r"(?:true_computation|false_computation)=%?([\w.\-]+)", line) + \
          [t.lstrip("%") for b in re.findall(r"branch_computations=\{([^}]*)\}", line) for t in b.split(", ")]
      sub, inner = max((_walk(comps, t) for t in targets), key=lambda branch: sum(branch[0].values()))
      kernels.update(sub)
      loops.extend(inner)
    elif op not in FREE:
      kind = re.search(r"kind=(\w+)", line) if op == "fusion" else None
      calls = re.search(r"calls=%?([\w.\-]+)", line)
      gemm = op == "fusion" and calls and ("gemm" in calls.group(1) or "dot" in calls.group(1))
      kernels["gemm" if gemm or op == "custom-call" and "gemm" in line else
              (kind.group(1) if kind else op)] += 1
  return kernels, loops


def loops_of(text: str) -> tuple[collections.Counter, list[Loop]]:
  """The entry computation's own kernels and its loops (nested)."""
  return _walk(_computations(text), "__entry__")


def per_call(kernels: collections.Counter, loops: list[Loop], trips) -> tuple[float, float]:
  """(kernels launched, host waits) per call. ``trips(loop)`` gives a data-dependent loop's
  iterations; a known-length loop runs its body ``trip`` times and its condition not at all (XLA
  keeps the count on the host); a data-dependent one runs its condition once more than its body
  and copies it to the host each time."""
  total, waits = float(sum(kernels.values())), 0.0
  for loop in loops:
    inner, inner_waits = per_call(loop.body, loop.loops, trips)
    if loop.trip is not None:
      total, waits = total + loop.trip * inner, waits + loop.trip * inner_waits
    else:
      n = trips(loop)
      total += n * inner + (n + 1) * loop.cond
      waits += n * inner_waits + n + 1
  return total, waits


def compile_only_device(target: str = H100):
  from jax.experimental import topologies
  try:
    topology = topologies.get_topology_desc(platform="cuda", topology="1x1x1", target_config=target)
  except Exception as error:  # noqa: BLE001  (no plugin: say what to install)
    raise SystemExit(f"gpu_kernels.py: error: no compile-only CUDA device ({error}); install "
                     "jax-cuda12-plugin and jax-cuda12-pjrt matching jax (see --help)") from error
  return topology.devices[0]


def _abstract(tree, sharding):
  import jax
  import jax.numpy as jnp
  return jax.tree.map(lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x), sharding=sharding), tree)


def newton_per_solve(env: str, physics: str, linesearch: str, batch: int, paths) -> tuple[float, str]:
  """Mean Newton iterations per batched solve from ``solver_iterations.py`` records: the row
  counted under ``linesearch`` if there is one, else under ``while`` (MJX's search as a loop that
  stops early: the same iterates as ``scan``, so the same Newton count); and which of the two."""
  rows = [r for path in paths for r in json.load(open(path))["rows"]
          if r["env"] == env and r["physics"] == physics and r["batch"] == batch]
  for loop in (linesearch, "while"):
    for r in rows:
      if r.get("linesearch", "while") == loop:
        return float(r["newton_per_batch"]["mean"]), loop
  raise SystemExit(f"gpu_kernels.py: error: no Newton count for {env}:{physics}:{linesearch} at "
                   f"batch {batch} in {', '.join(paths)}")


@dataclasses.dataclass
class Args:
  envs: tuple[str, ...] = ()
  """``name:physics:linesearch`` (linesearch ``scan`` or ``closed_form``), each compiled at ``--batch``."""
  batch: int = 256
  iterations: tuple[str, ...] = ("experiments/results/solver_iterations_cpu.json",
                                 "experiments/results/solver_iterations_cpu_fast.json",
                                 "experiments/results/solver_iterations_cpu_closed_form.json")
  """solver_iterations.py records giving each env program's Newton iterations per batched solve."""
  calibrate: tuple[str, ...] = ()
  """``name:physics:linesearch=decisions_per_s`` measured on the card (at ``--batch``): fitted."""
  check: tuple[str, ...] = ()
  """The same form, measured but not fitted (e.g. on another card, or held out): each is set beside
  its prediction."""
  learner: tuple[str, ...] = ()
  """bench_learner.py programs (``ours``, ``brax``, the ``ours_*`` variants), Hopper's shapes."""
  updates_per_step: int = 64
  counts: Optional[str] = None
  """An earlier ``--out`` to take the counts from instead of compiling (no plugin needed): its
  env and learner rows, refitted with this call's ``--calibrate`` and ``--check``."""
  out: Optional[str] = None


def env_row(spec: str, newton: tuple[float, str], a: Args, device) -> dict:
  """One env program's counts; ``newton``: its Newton iterations per batched solve and the loop
  they were counted under (``newton_per_solve``)."""
  import jax
  import jax.numpy as jnp
  import envs
  name, physics, linesearch = spec.split(":")
  newton, counted_under = newton
  env = envs.make(name, mode="ctc", physics=physics, linesearch=linesearch)
  sharding = jax.sharding.SingleDeviceSharding(device)
  keys = jax.random.split(jax.random.PRNGKey(0), a.batch)
  state = _abstract(jax.eval_shape(jax.vmap(env.reset), keys), sharding)
  action = jax.ShapeDtypeStruct((a.batch, env.action_size), jnp.float32, sharding=sharding)
  start = time.perf_counter()
  text = jax.jit(jax.vmap(env.step)).lower(state, action).compile().as_text()
  kernels, loops = loops_of(text)

  def trips(loop):
    if "solve/while" not in loop.name:
      raise SystemExit(f"gpu_kernels.py: error: {spec}: a data-dependent loop other than the solver's "
                       f"({loop.name}); only scan and closed_form are counted")
    return newton

  total, waits = per_call(kernels, loops, trips)
  solver = [lp for step in loops for lp in step.loops if "solve/while" in lp.name]
  return {"program": spec, "batch": a.batch, "compile_s": time.perf_counter() - start,
          "newton_per_solve": newton, "newton_counted_under": counted_under, "solves_per_physics_step": len(solver),
          "physics_steps": loops[0].trip if loops else None,
          "kernels_per_physics_step_outside_solver": sum(loops[0].body.values()) if loops else None,
          "kernels_per_newton_iteration": sum(solver[0].body.values()) + solver[0].cond + sum(
              lp.trip * sum(lp.body.values()) for lp in solver[0].loops) if solver else None,
          "kernels_per_decision": total, "host_waits_per_decision": waits}


def learner_row(which: str, a: Args, device) -> dict:
  import jax
  import bench_learner
  import envs
  from ctc_jax.sac.train import make_update
  env = envs.make("hopper", mode="mdp")
  b = bench_learner.Args(updates_per_step=a.updates_per_step)
  sharding = jax.sharding.SingleDeviceSharding(device)
  if which == "brax":
    call, carry, _ = bench_learner.brax(b, env)
  else:
    if which not in bench_learner.VARIANTS:
      raise SystemExit(f"gpu_kernels.py: error: unknown --learner {which}")
    config = bench_learner.learner_config(b, **bench_learner.VARIANTS[which])
    init, update = make_update(config, env, devices=[device])  # platform "gpu": the GPU's learner
    ts = jax.eval_shape(init, jax.random.PRNGKey(0))
    call = jax.jit(lambda ts, key: update(ts, key), donate_argnums=0)
    carry = (ts, jax.random.PRNGKey(0))
  start = time.perf_counter()
  args = _abstract(carry, sharding)
  text = (call.lower(args) if which == "brax" else call.lower(*args)).compile().as_text()
  kernels, loops = loops_of(text)
  steps = [lp for lp in loops if lp.trip == a.updates_per_step]
  if len(steps) != 1:
    raise SystemExit(f"gpu_kernels.py: error: {which}: expected one loop of {a.updates_per_step} steps")
  return {"program": which, "compile_s": time.perf_counter() - start,
          "kernels_per_gradient_step": sum(steps[0].body.values()), "by_kind": dict(steps[0].body),
          "kernels_per_call_outside": sum(kernels.values()), "nested_loops": len(steps[0].loops)}


def calibrate(rows: list[dict], measured: dict[str, float], checks: dict[str, float], batch: int) -> dict:
  """Least squares through the origin on the ``measured`` programs: seconds per batched decision =
  a·kernels + b·host waits. Each program also gets a range: its kernels times the smallest and the
  largest time per kernel (waits included) that any measured or checked program shows."""
  fit = [r for r in rows if r["program"] in measured]
  if len(fit) < 2:
    raise SystemExit("gpu_kernels.py: error: --calibrate needs at least two of the --envs programs")
  x = np.array([[r["kernels_per_decision"], r["host_waits_per_decision"]] for r in fit])
  y = np.array([batch / measured[r["program"]] for r in fit])
  (a, b), *_ = np.linalg.lstsq(x, y, rcond=None)
  rates = {**checks, **measured}
  per_kernel = {r["program"]: batch / rates[r["program"]] / r["kernels_per_decision"]
                for r in rows if r["program"] in rates}
  low, high = min(per_kernel.values()), max(per_kernel.values())
  for r in rows:
    seconds = a * r["kernels_per_decision"] + b * r["host_waits_per_decision"]
    r["predicted_decisions_per_s"] = batch / seconds
    r["predicted_range_decisions_per_s"] = [batch / (high * r["kernels_per_decision"]),
                                            batch / (low * r["kernels_per_decision"])]
    r["measured_decisions_per_s"] = measured.get(r["program"])
    if r["program"] in per_kernel:
      r["observed_us_per_kernel"] = per_kernel[r["program"]] * 1e6
    if r["program"] in checks:
      r["check_decisions_per_s"] = checks[r["program"]]
      r["predicted_over_check"] = r["predicted_decisions_per_s"] / checks[r["program"]]
  return {"us_per_kernel": a * 1e6, "us_per_host_wait": b * 1e6, "fitted_on": sorted(measured),
          "checked_on": sorted(checks), "us_per_kernel_range": [low * 1e6, high * 1e6]}


def _rates(items, option: str, programs) -> dict[str, float]:
  out = {}
  for item in items:
    spec, _, rate = item.partition("=")
    try:
      out[spec] = float(rate)
    except ValueError:
      out[spec] = -1.0
    if spec not in programs or not out[spec] > 0:
      raise SystemExit(f"gpu_kernels.py: error: {option} {item!r}: give name:physics:linesearch=rate "
                       "(decisions/s > 0) for one of --envs")
  return out


def main(argv=None) -> dict:
  from ctc_jax.cli import cli
  from ctc_jax.run.logger import write_json
  a = cli(Args, args=argv, description=__doc__)
  earlier = json.load(open(a.counts)) if a.counts else None
  if earlier:
    a = dataclasses.replace(a, envs=tuple(r["program"] for r in earlier["envs"]), learner=(),
                            batch=earlier["envs"][0]["batch"] if earlier["envs"] else a.batch)
  measured, checks = _rates(a.calibrate, "--calibrate", a.envs), _rates(a.check, "--check", a.envs)
  if checks and not measured:
    raise SystemExit("gpu_kernels.py: error: --check needs --calibrate")
  newton = {}
  for spec in () if earlier else a.envs:  # every spec checked before the first compile
    parts = spec.split(":")
    if len(parts) != 3 or parts[2] not in ("scan", "closed_form"):
      raise SystemExit(f"gpu_kernels.py: error: --envs {spec!r}: give name:physics:scan or name:physics:closed_form")
    newton[spec] = newton_per_solve(*parts, a.batch, a.iterations)
  device = None if earlier else compile_only_device()
  import jax
  result = {"target": earlier["target"] if earlier else device.device_kind,
            "compiled_with": earlier["compiled_with"] if earlier else f"jax {jax.__version__} (jax-cuda12-plugin's XLA)",
            "args": dataclasses.asdict(a), "envs": [], "learner": earlier["learner"] if earlier else []}
  for spec in a.envs:
    row = next(r for r in earlier["envs"] if r["program"] == spec) if earlier else env_row(spec, newton[spec], a, device)
    result["envs"].append(row)
    print(f"{spec} at {a.batch}: {row['kernels_per_decision']:.0f} kernels and "
          f"{row['host_waits_per_decision']:.0f} host waits per decision", flush=True)
  if measured:
    result["model"] = calibrate(result["envs"], measured, checks, a.batch)
    model = result["model"]
    print(f"fit: {model['us_per_kernel']:.2f} µs per kernel, {model['us_per_host_wait']:.1f} µs per host "
          f"wait; per kernel, waits included, {model['us_per_kernel_range'][0]:.2f}-"
          f"{model['us_per_kernel_range'][1]:.2f} µs", flush=True)
    for row in result["envs"]:
      low, high = row["predicted_range_decisions_per_s"]
      print(f"  {row['program']}: predicted {row['predicted_decisions_per_s']:.0f} decisions/s "
            f"({low:.0f}-{high:.0f})"
            + (f" (fitted on {row['measured_decisions_per_s']:.0f})" if row["measured_decisions_per_s"] else "")
            + (f" (check {row['check_decisions_per_s']:.0f})" if "check_decisions_per_s" in row else ""))
  for which in a.learner:
    row = learner_row(which, a, device)
    result["learner"].append(row)
    print(f"{which}: {row['kernels_per_gradient_step']} kernels per gradient step, "
          f"{row['kernels_per_call_outside']} per call outside the loop", flush=True)
  if a.out:
    write_json(pathlib.Path(a.out), result)
  return result


if __name__ == "__main__":
  main()
