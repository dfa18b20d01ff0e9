"""A device profile of the learner alone: kernels per gradient step and the device's busy share.

Builds the programs of ``bench_learner.py`` (``--which``: ours, its variants, brax), compiles and
warms each, then runs ``--calls`` calls of each under its own ``jax.profiler.trace`` (Perfetto
trace in ``--out``/<program>). From each trace: the device events (kernels and copies on the GPU's
streams), their number per gradient step, the summed device time per step against the wall time
per step (busy share: near 1 means compute-bound, well below 1 means the device waits on
launches), and the kernels that take the most time.

    python experiments/profile_learner.py --updates-per-step 64 --out /tmp/prof     # on a GPU
    python experiments/profile_learner.py --summarise /tmp/prof                      # re-read a trace
"""

from __future__ import annotations

import collections
import dataclasses
import glob
import gzip
import json
import os
import time
from typing import Optional

import jax
import tyro

HERE = os.path.dirname(os.path.abspath(__file__))
import bench_learner  # noqa: E402
import envs  # noqa: E402


@dataclasses.dataclass
class Args:
  updates_per_step: int = 64
  """G: gradient steps per call."""
  calls: int = 5
  which: tuple[str, ...] = ("ours", "ours_sequential", "brax")
  buffer_size: int = 2**20
  out: str = "/tmp/profile_learner"
  summarise: Optional[str] = None
  """Only re-read the traces (and summary.json) already in this directory."""
  top: int = 12


def summarise(out: str, program: str, steps: int, wall_s: float, top: int = 12,
              count: str = "gradient_steps", per: str = "step") -> dict:
  """One program's trace: device events, events per ``per`` (a gradient step; ``steps`` of them,
  stored as ``count``), device and wall µs per ``per``."""
  path = sorted(glob.glob(os.path.join(out, program, "plugins", "profile", "*", "perfetto_trace.json.gz")))[-1]
  events = json.load(gzip.open(path))["traceEvents"]
  names = {e["pid"]: e["args"]["name"] for e in events if e.get("ph") == "M" and e.get("name") == "process_name"}
  device = {pid for pid, name in names.items() if "/device:" in name}
  inside = [e for e in events if e.get("ph") == "X" and e["pid"] in device]
  by_name = collections.Counter()
  for e in inside:
    by_name[e["name"]] += e["dur"]
  busy_us = sum(e["dur"] for e in inside)
  return {"trace": os.path.relpath(path, out), "device_processes": sorted(names[p] for p in device),
          count: steps, "device_events": len(inside), f"events_per_{per}": len(inside) / steps,
          f"device_us_per_{per}": busy_us / steps, f"wall_us_per_{per}": 1e6 * wall_s / steps,
          "busy_share": busy_us / (1e6 * wall_s),
          f"top_kernels_us_per_{per}": [(k, round(v / steps, 2)) for k, v in by_name.most_common(top)]}


def main(argv=None):
  a = tyro.cli(Args, args=argv)
  if a.summarise:
    old = json.load(open(os.path.join(a.summarise, "summary.json")))
    for name, row in old.items():
      if isinstance(row, dict):
        wall_s = row["wall_us_per_step"] * row["gradient_steps"] / 1e6
        old[name] = summarise(a.summarise, name, row["gradient_steps"], wall_s, a.top)
    print(json.dumps(old, indent=1))
    return
  bl_args = bench_learner.Args(updates_per_step=a.updates_per_step, buffer_size=a.buffer_size)
  env = envs.make(bl_args.env, mode="mdp")
  programs = bench_learner.build_programs(bl_args, env, a.which, script="profile_learner.py")
  carries = {name: bench_learner.warm(call, carry)[0] for name, (call, carry, _) in programs.items()}
  result = {"device": str(jax.devices()[0].device_kind), "calls": a.calls}
  for name, (call, _, g) in programs.items():
    carry = carries[name]
    with jax.profiler.trace(os.path.join(a.out, name), create_perfetto_trace=True):
      start = time.perf_counter()
      for _ in range(a.calls):
        carry = call(carry)
      jax.block_until_ready(carry)
      wall_s = time.perf_counter() - start
    result[name] = summarise(a.out, name, a.calls * g, wall_s, a.top)
    json.dump(result, open(os.path.join(a.out, "summary.json"), "w"), indent=1)
    print(name, {k: v for k, v in result[name].items() if k != "top_kernels_us_per_step"}, flush=True)
  print(json.dumps(result, indent=1))


if __name__ == "__main__":
  main()
