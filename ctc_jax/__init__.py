"""The ctc-jax learner: SAC over (a, δ) for the three modes (mdp, ctc, constrained).

    config = TrainConfig(num_envs=64, total_env_steps=1_000_000)
    init, train_chunk, train = make_train(config, envs.make("hopper", mode="constrained"))
    state, metrics = jax.jit(jax.vmap(train))(jax.random.split(key, 4))   # 4 seeds at once
"""

from ctc_jax.sac.config import TrainConfig
from ctc_jax.evaluate import make_evaluate
from ctc_jax.policy import make_policy
from ctc_jax.sac.train import TrainState, make_train

__all__ = ["TrainConfig", "TrainState", "make_evaluate", "make_policy", "make_train"]
