"""What TF32 matrix products do to MJX's physics, measured on a CPU by emulating them.

On NVIDIA GPUs from Ampere on (A100, H100, H200) JAX's default matmul precision lets XLA round the
inputs of float32 products to TensorFloat-32: 10 mantissa bits instead of 23, float32 accumulation.
A CPU has no TF32, so here every ``dot_general`` the env step traces gets its inputs rounded to the
nearest TF32 value first (``tf32_round``), and test_parity's one-decision check (``exact`` physics,
float32, 120 states of Gymnasium's random-action episodes) runs with and without that rounding.
Each case runs in its own process: jax.numpy's functions are jitted, and a trace made without the
rounding would be reused by the next case.

    python experiments/tf32_physics.py        # about 15 minutes on the 2-core CPU
writes experiments/results/tf32_physics_cpu.json. envs.EnvConfig.matmul_precision (``highest``,
the default since) keeps the physics' products at float32 on a GPU. On a GPU,
``--on-device`` runs the same checks without emulation, with the physics' products at ``highest``
and at ``default`` (JAX's own; TF32 there): experiments/device_precision.sh.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from typing import Literal, Optional

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from ctc_jax.cli import cli  # noqa: E402

ENVS = ("hopper", "walker2d", "ant")


def tf32_round(x):
  """``x`` (float32) rounded to the nearest TF32 value (10 mantissa bits; ties away from zero)."""
  import jax
  import jax.numpy as jnp
  bits = jax.lax.bitcast_convert_type(x, jnp.int32)
  return jax.lax.bitcast_convert_type((bits + 0x1000) & jnp.int32(-0x2000), jnp.float32)


CASES = {  # name: (TF32 inputs emulated, EnvConfig.matmul_precision)
    "float32": (False, "default"), "tf32_emulated": (True, "default"),  # a CPU: float32 either way
    "highest": (False, "highest"), "default": (False, "default"),  # a GPU, as it computes
}


def worker(env_name: str, case: str) -> dict:
  """One case, in this process: test_parity's one-decision errors and the per-element check."""
  emulate, precision = CASES[case]
  import jax.numpy as jnp
  from jax._src.lax import lax as jax_lax

  import envs
  from envs.fidelity import one_decision_errors, parity_passes, parity_tolerance
  from tests.conftest import Batched

  original, traced = jax_lax.dot_general, [0]

  def dot_general(lhs, rhs, *args, **kwargs):
    traced[0] += 1
    lhs, rhs = jnp.asarray(lhs), jnp.asarray(rhs)
    if lhs.dtype == jnp.float32 and rhs.dtype == jnp.float32:
      lhs, rhs = tf32_round(lhs), tf32_round(rhs)
    return original(lhs, rhs, *args, **kwargs)

  if emulate:
    jax_lax.dot_general = dot_general  # jax.numpy's products call lax.dot_general through this module
  env = envs.make(env_name, mode="mdp", physics="exact", matmul_precision=precision)
  err = one_decision_errors(Batched(env), env_name)
  obs_tol, rew_tol = parity_tolerance(env_name)
  return {"env": env_name, "case": case, "tf32_inputs": emulate, "matmul_precision": precision,
          "products_traced": traced[0], **err,
          "obs_tol": obs_tol, "reward_tol": rew_tol, "obs_err_over_tol": err["obs_err"] / obs_tol,
          "passes": parity_passes(err, env_name), "per_element_obs": per_element_obs(env_name, precision)}


def per_element_obs(env_name: str, precision: str) -> list:
  """tests/test_backend.py's per-element check: 8 elements from δ_min to δ_max, 3 decisions of
  random actions in ``ctc`` mode; the observations after them."""
  import jax
  import jax.numpy as jnp
  import numpy as np

  import envs
  from tests.conftest import Batched
  c = Batched(envs.make(env_name, mode="ctc", physics="exact", matmul_precision=precision))
  state, rng = c.reset(jax.random.split(jax.random.PRNGKey(3), 8)), np.random.default_rng(0)
  for _ in range(3):
    action = rng.uniform(-1, 1, (8, c.env.action_size)).astype(np.float32)
    action[:, -1] = np.linspace(-1, 1, 8)
    state = c.step(state, jnp.asarray(action))
  return np.asarray(state.obs).tolist()


@dataclasses.dataclass(frozen=True)
class Args:
  envs: tuple[Literal[ENVS], ...] = ENVS
  on_device: bool = False
  """No emulation: the physics at matmul precision ``highest`` and ``default`` on this device (a
  GPU's TF32 is then real); without it, float32 and emulated TF32 inputs (any device)."""
  out: Optional[str] = None
  """JSON path; None: experiments/results/tf32_physics_<platform>.json."""
  worker: Optional[str] = None
  """(internal) ``ENV:CASE``: run one case in this process and print its JSON line."""


def main(argv=None):
  args = cli(Args, args=argv, description=__doc__)
  if args.worker:
    env_name, case = args.worker.split(":")
    print(json.dumps(worker(env_name, case)), flush=True)
    return
  if os.environ.get("JAX_ENABLE_X64"):
    raise SystemExit("tf32_physics.py: error: runs in float32; unset JAX_ENABLE_X64")
  rows, cases = [], ("highest", "default") if args.on_device else ("float32", "tf32_emulated")
  for env_name in args.envs:
    for case in cases:
      done = subprocess.run([sys.executable, os.path.abspath(__file__), "--worker", f"{env_name}:{case}"],
                            capture_output=True, text=True, check=True)
      rows.append(json.loads(done.stdout.strip().splitlines()[-1]))
      r = rows[-1]
      second = case == cases[1]
      if second:  # against the first case's row, just before
        import numpy as np
        diff = np.abs(np.array(r["per_element_obs"]) - np.array(rows[-2]["per_element_obs"]))
        r["per_element_vs_first"] = {"max_abs": float(diff.max()), "above_1e-3": int((diff > 1e-3).sum()),
                                       "of": int(diff.size)}
      print(f"{env_name:9} {case:13} obs error {r['obs_err']:.2e} "
            f"({r['obs_err_over_tol']:7.1f}x the tolerance {r['obs_tol']:.0e}), reward error "
            f"{r['reward_err']:.2e}, {r['products_traced']} products rounded: "
            f"{'passes' if r['passes'] else 'FAILS'}"
            + (f"; per-element, 3 decisions: {r['per_element_vs_first']['max_abs']:.2e} from {cases[0]}"
               if second else ""), flush=True)
  import jax
  device = jax.devices()[0]
  name = (f"{device.platform}:{device.device_kind}" if device.platform != "cpu"
          else f"cpu ({os.cpu_count()} cores)")
  out = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                 f"tf32_physics_{device.platform}.json")
  with open(out, "w") as f:
    json.dump({"device": name, "jax": jax.__version__, "physics": "exact", "cases": list(cases),
               "precision": "float32", "check": "test_parity's one-decision check (envs.fidelity)",
               "emulation": ("none: the products at matmul precision highest and default on this device"
                             if args.on_device else
                             "every float32 dot_general's inputs rounded to the nearest TF32 value"),
               "per_element": "tests/test_backend.py's per-element check (8 elements, delta_min to delta_max, "
                              "3 decisions, ctc mode): max |obs difference| of the second case from the first",
               "rows": rows}, f, indent=1)
  print(f"wrote {out}")


if __name__ == "__main__":
  main()
