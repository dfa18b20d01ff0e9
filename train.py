"""Train SAC on a (constrained) CTC-MDP, where the policy also picks each decision's physics timestep.

    python train.py --env ant --num-envs 256                 # GPU-sized defaults, constrained mode
    python train.py --env hopper --mode mdp --total-env-steps 100000
    python train.py --resume runs/hopper-constrained-s0-...  # continue a run bit-for-bit

A run directory holds config.json (the resolved config), metrics.jsonl and TensorBoard scalars,
orbax checkpoints of the whole train state, and curves.png. Work runs in compiled calls of
about --chunk-seconds each; Ctrl-C (or SIGTERM) finishes the call in flight, saves a checkpoint and
exits with code 130 (143; a second signal aborts at once). Bad options are refused with one line and
exit code 2 before anything compiles; a checkpoint that cannot be saved stops the run with one line
and exit code 1.
"""

import sys

from ctc_jax.cli import main

if __name__ == "__main__":
  sys.exit(main())
