"""Each mode's short Hopper run on this machine, as JSON: its chunk metrics, an evaluation and the sum
of the actor's parameters. Run it at two commits and compare the files to check that a change which
should not alter training (a refactor, a deleted option) leaves the same seed and config training
the same way, to the bit:

    python experiments/benchmarks/mode_metrics.py /tmp/before.json   # at the old commit
    python experiments/benchmarks/mode_metrics.py /tmp/after.json    # at the new one
    cmp /tmp/before.json /tmp/after.json
"""

import json
import sys

import jax
import numpy as np

import envs
from ctc_jax import TrainConfig, make_evaluate, make_train

CONFIG = TrainConfig.of(num_envs=8, total_env_steps=8 * 40, iterations_per_chunk=20, batch_size=32,
                        updates_per_step=2, buffer_size=2000, learning_starts=80, actor_hidden=(32, 32),
                        critic_hidden=(32, 32), eval_envs=2)


def mode_metrics(mode: str) -> dict:
  env = envs.make("hopper", mode=mode)
  init, train_chunk, _ = make_train(CONFIG, env)
  chunk, state, rows = jax.jit(train_chunk), init(jax.random.PRNGKey(3)), []
  for _ in range(2):
    state, metrics = chunk(state)
    rows.append({k: float(np.asarray(v)) for k, v in jax.device_get(metrics).items()})
  evaluation = jax.device_get(jax.jit(make_evaluate(CONFIG, env))(state, jax.random.PRNGKey(4)))
  return {"chunks": rows, "eval": {k: float(np.asarray(v)) for k, v in evaluation.items()},
          "actor": float(sum(np.abs(np.asarray(x)).sum() for x in jax.tree.leaves(state.learner.actor_params)))}


if __name__ == "__main__":
  out = {mode: mode_metrics(mode) for mode in ("mdp", "ctc", "constrained")}
  with open(sys.argv[1], "w") as f:
    json.dump(out, f, indent=1, sort_keys=True)
