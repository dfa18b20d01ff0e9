"""The reference a CPU user knows: Stable-Baselines3's SAC on Gymnasium's Hopper-v5, one env, its
default hyperparameters (one gradient step of batch 256 per env step, 2×256 networks), timed on
this machine. It needs its own environment (PyTorch and SB3 are not our dependencies):

    python3 -m venv /tmp/sb3 && /tmp/sb3/bin/pip install torch --index-url https://download.pytorch.org/whl/cpu
    /tmp/sb3/bin/pip install stable-baselines3 "gymnasium[mujoco]"
    /tmp/sb3/bin/python experiments/benchmarks/sb3_sac_reference.py --out experiments/results/sb3_sac_cpu.json

It trains ``--warmup`` steps (random actions, then the first updates, untimed), then times
``--steps`` more in ``--repeats`` blocks, and writes env steps/s per block with the versions,
the processor and the torch threads.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time


def cpu_model() -> str:
  try:
    for line in open("/proc/cpuinfo"):
      if line.startswith("model name"):
        return line.split(":", 1)[1].strip()
  except OSError:
    pass
  return platform.processor() or "unknown"


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
  parser.add_argument("--env", default="Hopper-v5")
  parser.add_argument("--warmup", type=int, default=1_000)
  parser.add_argument("--steps", type=int, default=1_000)
  parser.add_argument("--repeats", type=int, default=3)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--out", required=True)
  args = parser.parse_args()

  import gymnasium
  import mujoco
  import stable_baselines3
  import torch
  from stable_baselines3 import SAC

  model = SAC("MlpPolicy", gymnasium.make(args.env), seed=args.seed, device="cpu", verbose=0)
  model.learn(args.warmup)  # learning_starts = 100: random actions, then one update per step
  rates = []
  for _ in range(args.repeats):
    start = time.perf_counter()
    model.learn(args.steps, reset_num_timesteps=False)
    rates.append(args.steps / (time.perf_counter() - start))
    print(f"{args.env}: {rates[-1]:.1f} env steps/s", flush=True)
  out = {"env": args.env, "algorithm": "SB3 SAC, default hyperparameters", "warmup_steps": args.warmup,
         "steps_per_block": args.steps, "env_steps_per_second": rates,
         "mean_env_steps_per_second": sum(rates) / len(rates),
         "hours_per_1m_env_steps": 1e6 / (sum(rates) / len(rates)) / 3600,
         "versions": {"stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
                      "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__},
         "cpu": cpu_model(), "cores": os.cpu_count(), "torch_threads": torch.get_num_threads()}
  with open(args.out, "w") as f:
    json.dump(out, f, indent=1)
  print(json.dumps({k: out[k] for k in ("mean_env_steps_per_second", "hours_per_1m_env_steps", "cpu")}))


if __name__ == "__main__":
  main()
