"""The ctc-jax learner: SAC over (a, δ) for the three modes (mdp, ctc, constrained).

    config = TrainConfig.of(num_envs=64, total_env_steps=1_000_000, batch_size=512)  # flat names
    config = TrainConfig(num_envs=64, sac=SACConfig(batch_size=512))  # the same, by part
    init, train_chunk, train = make_train(config, envs.make("hopper", mode="constrained"))
    state, metrics = jax.jit(jax.vmap(train))(jax.random.split(key, 4))   # 4 seeds at once

The names below load on first use, so that importing ``ctc_jax.cli`` (the command line) sets up
the process before jax is imported.
"""

import importlib

_EXPORTS = {"TrainConfig": "ctc_jax.sac.config", "SACConfig": "ctc_jax.sac.config",
            "DualConfig": "ctc_jax.sac.config", "GuardConfig": "ctc_jax.sac.config",
            "ImplConfig": "ctc_jax.sac.config", "EnvSpec": "ctc_jax.spec", "TrainState": "ctc_jax.sac.train",
            "make_evaluate": "ctc_jax.evaluate", "make_policy": "ctc_jax.policy",
            "make_train": "ctc_jax.sac.train"}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
  if name in _EXPORTS:
    return getattr(importlib.import_module(_EXPORTS[name]), name)
  raise AttributeError(f"module 'ctc_jax' has no attribute {name!r}")
