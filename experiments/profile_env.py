"""A device profile of one env's step: kernels per decision and the device's busy share.

Builds ``bench_env.py``'s case (``jax.vmap(env.step)`` over ``--batch`` envs, ``per_element``: each
element its own δ, or ``fixed``), compiles and warms it, then runs ``--calls`` calls of
``--decisions`` decisions under ``jax.profiler.trace`` (Perfetto trace in ``--out``/<case>) and
reads the trace as ``profile_learner.py`` does: device events per decision, device time per decision
against wall time (busy share well below 1: the device waits on launches or the host), and the
kernels that take the most time. Keep ``--decisions`` small: `exact` runs every solver iteration
as its own kernels, so one Ant decision is tens of thousands of events.

    python experiments/profile_env.py --env ant --physics exact --batch 256 --out /tmp/prof_env   # on a GPU
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import tyro

HERE = os.path.dirname(os.path.abspath(__file__))
import bench_env  # noqa: E402
from profile_learner import summarise  # noqa: E402


@dataclasses.dataclass
class Args:
  env: str = "ant"
  physics: str = "exact"
  batch: int = 256
  variant: str = "per_element"
  decisions: int = 1
  """Decisions per call (each of frame_skip physics steps)."""
  calls: int = 2
  out: str = "/tmp/profile_env"
  top: int = 15


def main(argv=None):
  a = tyro.cli(Args, args=argv)
  if a.variant not in ("fixed", "per_element"):
    raise SystemExit(f"profile_env.py: error: variant must be fixed or per_element, got {a.variant!r}")
  case = bench_env.build(bench_env.Case(a.env, a.physics, a.batch, a.variant, a.decisions))
  key = jax.random.PRNGKey(0)
  state = jax.block_until_ready(case.run(case.init(jax.random.split(key, a.batch)), key))  # warm
  name = case.label.replace("/", "_")
  with jax.profiler.trace(os.path.join(a.out, name), create_perfetto_trace=True):
    start = time.perf_counter()
    for i in range(a.calls):
      state = case.run(state, jax.random.fold_in(key, i))
    jax.block_until_ready(state)
    wall_s = time.perf_counter() - start
  row = {"device": str(jax.devices()[0].device_kind), "case": case.label, "batch": a.batch,
         "decisions_per_s": a.batch * a.calls * a.decisions / wall_s,
         **summarise(a.out, name, a.calls * a.decisions, wall_s, a.top, count="decisions",
                     per="decision")}
  json.dump(row, open(os.path.join(a.out, f"summary_{name}.json"), "w"), indent=1)
  print(json.dumps(row, indent=1))


if __name__ == "__main__":
  main()
