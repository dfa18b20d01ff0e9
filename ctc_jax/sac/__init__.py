"""The learner: its config, networks, losses (critic, actor, temperature, dual), the update, the
train state and ``make_train``, the whole training loop as pure functions."""
