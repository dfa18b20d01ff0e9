"""``python train.py --env ant --num-envs 256``: the trainer's command line (``ctc_jax.cli``; the
same as ``ctc-train``). ``python train.py --help`` lists the options."""

import sys

from ctc_jax.cli import main

if __name__ == "__main__":
  sys.exit(main())
