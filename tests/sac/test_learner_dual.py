"""The Lagrange multiplier's update (ctc_jax/sac/dual.py) alone, then in closed loop on the probe: λ
re-engages within a bounded number of gradient steps from any state, slack or violated."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ctc_jax import make_train
from ctc_jax.sac import dual
from ctc_jax.sac.config import DualConfig, TrainConfig
from envs.probe import TrackingProbe

PROJECTED = DualConfig(dual_lr=1e-3, dual_kp=0.0, init_lambda=1e-10, dual_margin=0.0)


def _run(config, penalties, state=None):
  state = dual.init(config) if state is None else state
  lams = []
  for p in penalties:
    state = dual.update(config, state, jnp.float32(p))
    lams.append(float(state.lam))
  return state, np.array(lams)


def test_projected_step_lifts_lambda_from_1e_10_at_a_rate_independent_of_lambda():
  # 20 % violation (penalty -0.2), K_i = 1e-3: λ rises 2e-4 per step, so 0.2 after 1000 steps.
  _, lams = _run(PROJECTED, [-0.2] * 1000)
  np.testing.assert_allclose(lams[[0, 499, 999]], [2e-4, 0.1, 0.2], rtol=1e-3)


def test_slack_drives_lambda_to_exactly_zero_then_a_violation_reengages_it():
  config = dataclasses.replace(PROJECTED, init_lambda=1.0)
  state, slack = _run(config, [0.3] * 5000)  # decisions 30 % longer than Δ
  assert slack.min() == 0.0 and slack[3333] == 0.0  # 1 / (1e-3 · 0.3) steps to reach 0
  _, violated = _run(config, [-0.2] * 1000, state)
  assert violated[0] > 0.0 and violated[-1] == pytest.approx(0.2, rel=1e-3)


def test_pid_proportional_term_answers_at_the_first_step():
  config = dataclasses.replace(PROJECTED, dual_kp=0.5, dual_kd=0.25, init_lambda=0.0)
  _, lams = _run(config, [0.1, -0.2, -0.2])
  # step 1 slack: λ = max(0, -0.05) = 0; step 2: 0.5·0.2 + K_i·0.2 + 0.25·(0.2 - (-0.1))
  np.testing.assert_allclose(lams, [0.0, 0.1 + 2e-4 + 0.075, 0.1 + 4e-4], rtol=1e-5)


def test_p_term_on_violations_only_releases_lambda_through_the_integral():
  symmetric = dataclasses.replace(PROJECTED, dual_kp=10.0, init_lambda=1.0)
  one_sided = dataclasses.replace(symmetric, dual_kp_slack=0.0)
  penalties = [-0.1, 0.3, 0.3]  # a violation, then slack of 30 %
  _, symmetric_lams = _run(symmetric, penalties)
  np.testing.assert_allclose(symmetric_lams, [1.0 + 1e-4 + 1.0, 0.0, 0.0], rtol=1e-5)  # slack: 10·(-0.3) + I < 0
  _, lams = _run(one_sided, penalties)
  # the violation answers as before; in slack λ = I, which falls by K_i·0.3 per step
  np.testing.assert_allclose(lams, [1.0 + 1e-4 + 1.0, 1.0 + 1e-4 - 3e-4, 1.0 + 1e-4 - 6e-4], rtol=1e-5)
  _, same = _run(dataclasses.replace(symmetric, dual_kp_slack=10.0), penalties)
  np.testing.assert_array_equal(same, symmetric_lams)


def test_margin_moves_the_held_target_to_one_plus_margin_times_delta():
  config = dataclasses.replace(PROJECTED, dual_margin=0.05, init_lambda=0.0)
  # decisions at exactly Δ (penalty 0) violate the 1.05·Δ target: λ rises by K_i·0.05 per step
  _, lams = _run(config, [0.0] * 100)
  np.testing.assert_allclose(lams[-1], 100 * 1e-3 * 0.05, rtol=1e-4)
  _, lams = _run(config, [0.05] * 100)  # at the target: λ stays where it is
  assert lams.max() == 0.0


def test_negative_or_bad_dual_settings_are_refused():
  for kwargs, message in ((dict(dual_lr=-1.0), "dual_lr must be a finite number >= 0"),
                          (dict(init_lambda=-0.1), "init_lambda must be a finite number >= 0"),
                          (dict(init_lambda=float("inf")), "init_lambda must be a finite number >= 0"),
                          (dict(dual_window=0), "dual_window must be >= 1"),
                          (dict(dual_margin=-0.1), "dual_margin must be a finite number >= 0"),
                          (dict(dual_kp_slack=-1.0), "dual_kp_slack must be a finite number >= 0"),
                          (dict(episode_ema_rate=5.0), r"episode_ema_rate must be in \(0, 1\]")):
    with pytest.raises(ValueError, match=message):
      TrainConfig.of(**kwargs).validate()


# -- closed loop on the probe (which rewards short δ, so the budget binds) --------------------

# Three phases, one train state carried through them (without λ the policy decides below any
# budget): A, λ = 1e-10 and the policy's time action set 20 % below
# Δ = 0.1 s; B, slack: Δ lowered to 0.07 s; C, violated again: Δ raised to 0.125 s. The linear time
# map, so that changing Δ does not move the map. With the default PID dual (K_i = 3e-3, K_p = 10)
# the probe is back at 0.97·Δ after 106 (A) and 50 (C) gradient steps and then averages 0.968·Δ and
# 0.950·Δ (experiments/results/dual_study.json); the bound leaves a margin of ~5x for other CPUs'
# float noise.
BOUND = 500
MEAN_AFTER = 0.94
PHASES = (("A_violated_from_frozen", 0.1), ("B_slack", 0.07), ("C_violated_again", 0.125))
PROBE = TrainConfig.of(num_envs=16, total_env_steps=16 * 25, iterations_per_chunk=25, batch_size=128,
                       updates_per_step=1, buffer_size=50_000, learning_starts=320, actor_hidden=(64, 64),
                       critic_hidden=(64, 64), target_entropy=0.0, actor_lr=1e-3, critic_lr=1e-3,
                       alpha_lr=1e-3, init_lambda=1e-10, eval_envs=8,
                       train_budget_guard="off")  # the dual alone: no guard lengthens the decisions


def _set_time_action(state, env, decision_dt):
  """The actor's time-action mean at the u of ``decision_dt``, in every state."""
  u = float(env.config.action_from_sim_dt(decision_dt / env.config.frame_skip))
  params = jax.tree.map(lambda x: x, state.learner.actor_params)
  layers = params["params"]["MLP_0"]
  last = layers[sorted(layers)[-1]]
  last["kernel"] = last["kernel"].at[:, env.action_size - 1].set(0.0)
  last["bias"] = last["bias"].at[env.action_size - 1].set(np.arctanh(u))
  return state.replace(learner=state.learner.replace(actor_params=params))


@pytest.fixture(scope="module")
def scenario():
  """Per phase: the gradient steps until the pooled on-policy decision time, once below 0.97·Δ, is
  back at it (None if never), its mean from then on, and λ's range."""
  state, out = None, {}
  for phase, target in PHASES:
    env = TrackingProbe("constrained", target_decision_dt=target, time_map="linear")
    init, train_chunk, _ = make_train(PROBE, env)
    chunk = jax.jit(train_chunk)
    if state is None:
      state = _set_time_action(jax.jit(init)(jax.random.PRNGKey(0)), env, 0.8 * target)
    start, rows = int(state.grad_steps), []
    for _ in range(100):  # chunks of 25 gradient steps
      state, m = chunk(state)
      rows.append([float(m[k]) for k in ("grad_steps", "pooled_decision_dt", "lam")])
    steps, pooled, lam = np.array(rows).T
    low = np.flatnonzero(pooled < 0.97 * target)
    ok = np.flatnonzero(pooled >= 0.97 * target)
    ok = ok[ok > low[0]] if len(low) else ok
    out[phase] = {"target_decision_dt": target, "lam_min": lam.min(), "lam_max": lam.max(),
                  "grad_steps_to_reach_0.97": int(steps[ok[0]] - start) if len(ok) else None,
                  "pooled_mean_after_reach": float(pooled[ok[0]:].mean()) if len(ok) else None}
  return out


def test_from_lambda_1e_10_and_decisions_20_percent_short_the_budget_is_restored(scenario):
  a = scenario["A_violated_from_frozen"]
  assert a["grad_steps_to_reach_0.97"] is not None and a["grad_steps_to_reach_0.97"] <= BOUND
  assert a["pooled_mean_after_reach"] >= MEAN_AFTER * a["target_decision_dt"]
  assert a["lam_max"] > 0.1  # from 1e-10: λ rose by 9 orders of magnitude (Adam on log λ: none)


def test_after_a_slack_phase_a_new_violation_is_answered_within_the_same_bound(scenario):
  b, c = scenario["B_slack"], scenario["C_violated_again"]
  assert b["lam_min"] == 0.0  # the slack phase took λ all the way down
  assert c["grad_steps_to_reach_0.97"] is not None and c["grad_steps_to_reach_0.97"] <= BOUND
  assert c["pooled_mean_after_reach"] >= MEAN_AFTER * c["target_decision_dt"]
