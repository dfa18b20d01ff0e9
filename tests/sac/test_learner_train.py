"""The compiled training loop: compile-once, determinism, seeds under vmap, evaluation,
learning on the probe env (SAC improves; constrained holds Δ; ctc drifts toward δ_min),
multi-device on forced CPU devices, and a smoke chunk on the real MJX hopper."""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import envs
from ctc_jax import TrainConfig, make_evaluate, make_train
from ctc_jax.sac.config import ImplConfig
from envs.probe import TrackingProbe

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

TINY = TrainConfig.of(num_envs=4, total_env_steps=4 * 20 * 2, iterations_per_chunk=20, batch_size=16,
                      updates_per_step=2, buffer_size=400, learning_starts=40, actor_hidden=(16, 16),
                      critic_hidden=(16, 16), eval_envs=4)

LOSSES = ("critic_loss", "actor_loss", "alpha_loss", "dual_loss")


def test_train_chunk_compiles_once_across_chunks():
  traces = []
  init, train_chunk, _ = make_train(TINY, TrackingProbe("constrained"))

  def counted(state):
    traces.append(1)
    return train_chunk(state)

  chunk = jax.jit(counted)
  state = init(jax.random.PRNGKey(0))
  for _ in range(3):
    state, metrics = chunk(state)
  assert len(traces) == 1 and chunk._cache_size() == 1
  assert int(metrics["env_steps"]) == 3 * 20 * 4
  assert int(metrics["grad_steps"]) == (3 * 20 - 9) * 2  # updates start once 40 env steps are in


def test_a_chunk_split_over_calls_of_any_length_is_the_chunk_in_one_call():
  """The host paces chunks (ctc_jax/run/pacing.py): the length is a traced argument, so 3 + 8 + 9
  iterations compile once and give the 20-iteration chunk's state exactly, and the last call's
  metrics are the chunk's, exactly (the state sums a chunk's iterations in one order)."""
  init, train_chunk, _ = make_train(TINY, TrackingProbe("constrained"))
  chunk = jax.jit(train_chunk)
  state = init(jax.random.PRNGKey(3))
  whole, whole_metrics = chunk(state, jnp.int32(20))
  split = state
  for n in (3, 8, 9):
    split, metrics = chunk(split, jnp.int32(n))
  assert chunk._cache_size() == 1
  for x, y in zip(jax.tree.leaves(whole), jax.tree.leaves(split)):
    np.testing.assert_array_equal(x, y)
  # Under vmap over seeds, a host may say where the calls start (so prefill needs no batched
  # predicate): the same state as reading the phase from the state, up to XLA's rounding (the two
  # graphs fuse differently).
  stacked = jax.tree.map(lambda x: jnp.stack([x, x]), state)
  read, _ = jax.jit(jax.vmap(train_chunk, in_axes=(0, None)))(stacked, jnp.int32(20))
  told = jax.jit(jax.vmap(train_chunk, in_axes=(0, None, None)))
  first, _ = told(stacked, jnp.int32(7), jnp.int32(0))  # prefill ends inside the next call
  second, _ = told(first, jnp.int32(13), jnp.int32(7))
  for x, y, z in zip(jax.tree.leaves(read), jax.tree.leaves(second), jax.tree.leaves(whole)):
    np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(z, y[1], rtol=1e-4, atol=5e-5)
  last, expected = jax.device_get(metrics), jax.device_get(whole_metrics)
  assert set(last) == set(expected) and expected["episodes"] > 0
  for name, value in expected.items():
    np.testing.assert_array_equal(last[name], value, err_msg=name)

def test_a_chunk_traces_the_physics_once():
  """The loop's zero sums and its body each trace an iteration; the env step is jitted, so the
  physics (for MJX the slowest part to trace: 5.5 of Hopper's 15.6 s per chunk on the 2-core CPU)
  is traced once per chunk program."""
  env = TrackingProbe("constrained")
  traces, step = [], env.step
  env.step = lambda env_state, action: (traces.append(1), step(env_state, action))[1]
  init, train_chunk, _ = make_train(TINY, env)
  state = jax.eval_shape(init, jax.random.PRNGKey(0))
  jax.jit(train_chunk).trace(state, jnp.int32(1), jnp.int32(0), jnp.int32(20))
  assert len(traces) == 1


def test_a_traced_chunk_length_makes_one_program_for_every_chunk_length():
  """The per-chunk guard's credit starts again every chunk: with the chunk length passed as an
  argument (as train.py does), configs that differ only in it lower to the same program (so the
  persistent cache serves a resume with another --iterations-per-chunk), and the run is that
  config's run; the length is not ignored (another one gives another credit)."""
  long_chunks, short_chunks = TINY, TINY.replace(iterations_per_chunk=10)
  assert long_chunks.guard.train_budget_guard == "chunk_pooled"
  (init, told, _), (_, default, _) = (make_train(cfg, TrackingProbe("constrained"))
                                      for cfg in (long_chunks, short_chunks))
  told, default = jax.jit(told), jax.jit(default)
  state = init(jax.random.PRNGKey(5))
  lowered = [fn.lower(state, jnp.int32(1), jnp.int32(0), jnp.int32(10)).as_text() for fn in (told, default)]
  assert lowered[0] == lowered[1]
  a = b = c = state
  for start in (0, 10):
    a, _ = told(a, jnp.int32(10), jnp.int32(start), jnp.int32(10))
    b, _ = default(b, jnp.int32(10), jnp.int32(start))
    c, _ = told(c, jnp.int32(10), jnp.int32(start), jnp.int32(20))
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
    np.testing.assert_array_equal(x, y)
  assert not np.array_equal(a.chunk_credit, c.chunk_credit)



def test_train_chunk_is_deterministic_given_the_state():
  init, train_chunk, _ = make_train(TINY, TrackingProbe("constrained"))
  chunk = jax.jit(train_chunk)
  state, _ = chunk(init(jax.random.PRNGKey(1)))
  a, ma = chunk(state)
  b, mb = chunk(state)
  for x, y in zip(jax.tree.leaves((a, ma)), jax.tree.leaves((b, mb))):
    np.testing.assert_array_equal(x, y)


def test_train_runs_a_last_chunk_shorter_than_the_others():
  config = TINY.replace(total_env_steps=4 * (20 + 7))
  state, metrics = jax.jit(make_train(config, TrackingProbe("constrained"))[2])(jax.random.PRNGKey(0))
  assert config.num_chunks == 2 and metrics["critic_loss"].shape == (2,)
  assert int(state.env_steps) == 4 * 27 and list(np.asarray(metrics["env_steps"])) == [80, 108]


def test_vmap_over_two_seeds_gives_two_different_finite_runs():
  _, _, train = make_train(TINY, TrackingProbe("constrained"))
  state, metrics = jax.jit(jax.vmap(train))(jax.random.split(jax.random.PRNGKey(2), 2))
  assert metrics["critic_loss"].shape == (2, TINY.num_chunks)
  for name in LOSSES + ("reward", "alpha", "lam"):
    assert np.all(np.isfinite(metrics[name])), name
  actor_a, actor_b = (jax.tree.map(lambda x: x[i], state.learner.actor_params) for i in range(2))
  assert not np.allclose(jax.tree.leaves(actor_a)[0], jax.tree.leaves(actor_b)[0])
  assert metrics["reward"][0, -1] != metrics["reward"][1, -1]


@pytest.mark.parametrize("mode", ["mdp", "ctc"])
def test_other_modes_run_with_lambda_fixed_at_zero(mode):
  init, train_chunk, _ = make_train(TINY, TrackingProbe(mode))
  state, metrics = jax.jit(train_chunk)(init(jax.random.PRNGKey(3)))
  state, metrics = jax.jit(train_chunk)(state)
  assert float(metrics["lam"]) == 0.0 and float(metrics["dual_loss"]) == 0.0
  assert np.isfinite(float(metrics["critic_loss"]))
  if mode == "mdp":
    assert float(metrics["decision_dt"]) == pytest.approx(0.1)


def test_the_learner_config_turns_lambda_on_or_off_whatever_the_env_mode():
  # λ on over a ctc env: the dual moves (the graph is the constrained probe's: a cached compilation)
  init, train_chunk, _ = make_train(TINY.replace(constrained=True), TrackingProbe("ctc"))
  _, metrics = jax.jit(train_chunk)(init(jax.random.PRNGKey(3)))
  assert float(metrics["dual_loss"]) != 0.0
  # λ off over a constrained env
  init, train_chunk, _ = make_train(TINY.replace(constrained=False), TrackingProbe("constrained"))
  _, metrics = jax.jit(train_chunk)(init(jax.random.PRNGKey(3)))
  assert float(metrics["lam"]) == 0.0 and float(metrics["dual_loss"]) == 0.0
  with pytest.raises(ValueError, match="needs a time action"):
    make_train(TINY.replace(constrained=True), TrackingProbe("mdp"))


def _learner_after_update(cfg, env, **options):
  """The learned leaves (actor, critics, log α, λ) after one ``make_update`` call (G steps) on a
  replay of random transitions, from seed 0."""
  from ctc_jax.sac.train import make_update
  init, update = make_update(cfg.replace(**options), env)
  state = jax.jit(init)(jax.random.PRNGKey(0))
  data = jax.tree.map(lambda x: jax.random.uniform(jax.random.PRNGKey(1), x.shape, x.dtype),
                      state.buffer.data)
  state = state.replace(buffer=state.buffer.replace(
      data=data.replace(terminal=jnp.zeros_like(data.terminal), done=jnp.zeros_like(data.done)),
      count=jnp.full_like(state.buffer.count, state.buffer.data.obs.shape[0])))
  state, _ = jax.jit(update)(state, jax.random.PRNGKey(2))
  learner = state.learner
  return {"actor": jax.tree.leaves(learner.actor_params), "critic": jax.tree.leaves(learner.critic_params),
          "alpha": [learner.log_alpha], "lam": [learner.dual.lam]}


def _max_diff(a: dict, b: dict, parts=("actor", "critic", "alpha", "lam")) -> float:
  return max(float(jnp.max(jnp.abs(x - y))) for part in parts for x, y in zip(a[part], b[part]))


UPDATE_CFG = TINY.replace(updates_per_step=4, learning_starts=0)


def test_unrolled_steps_and_batched_passes_compute_the_same_update():
  env = TrackingProbe("constrained")
  base = _learner_after_update(UPDATE_CFG, env)
  initial = jax.tree.leaves(make_train(UPDATE_CFG, env)[0](jax.random.PRNGKey(0)).learner.actor_params)
  assert _max_diff(base, {"actor": initial}, ("actor",)) > 1e-4  # the four steps changed the actor
  for options in ({"learner_unroll": 4}, {"learner_unroll": 3}, {"update_passes": "batched"}):
    assert _max_diff(base, _learner_after_update(UPDATE_CFG, env, **options)) < 1e-5, options


def test_flat_params_carry_one_vector_per_network_and_give_back_the_trees():
  from ctc_jax.sac.updates import ParamLayout
  init, _, _ = make_train(UPDATE_CFG, TrackingProbe("constrained"))
  learner = init(jax.random.PRNGKey(0)).learner
  layout, flat = ParamLayout.flatten(learner)
  sizes = {name: sum(x.size for x in jax.tree.leaves(getattr(learner, name)))
           for name in ("critic_params", "target_critic_params", "actor_params")}
  for name, size in sizes.items():
    assert getattr(flat, name).shape == (size,), name
  back = layout.trees(flat)
  for name in sizes:
    assert jax.tree.structure(getattr(back, name)) == jax.tree.structure(getattr(learner, name))
    assert all(bool(jnp.array_equal(x, y)) for x, y in
               zip(jax.tree.leaves(getattr(back, name)), jax.tree.leaves(getattr(learner, name))))
  assert ParamLayout().trees(learner) is learner


def _opt_steps(opt_state) -> int:
  """Adam's step count in an optimiser state."""
  counts = [int(x) for x in jax.tree.leaves(opt_state) if x.dtype == jnp.int32 and x.ndim == 0]
  assert counts and len(set(counts)) == 1
  return counts[0]


def test_policy_delay_steps_the_actor_and_alpha_on_every_kth_gradient_step_of_the_run():
  from ctc_jax.sac.train import make_update
  env = TrackingProbe("constrained")
  for delay, actor_steps in ((1, (4, 8)), (2, (2, 4)), (3, (2, 3))):  # 3: steps 0, 3 | 6
    init, update = make_update(UPDATE_CFG.replace(policy_delay=delay), env)
    state = jax.jit(init)(jax.random.PRNGKey(0))
    before = state.learner.actor_params
    counts = []
    for key in (1, 2):  # two iterations of G = 4 gradient steps: the run's steps 0-3, 4-7
      state, _ = jax.jit(update)(state, jax.random.PRNGKey(key))
      counts.append((_opt_steps(state.learner.actor_opt_state), _opt_steps(state.learner.alpha_opt_state),
                     _opt_steps(state.learner.critic_opt_state)))
    assert counts == [(actor_steps[0],) * 2 + (4,), (actor_steps[1],) * 2 + (8,)], (delay, counts)
    assert _max_diff({"actor": jax.tree.leaves(before)}, {"actor": jax.tree.leaves(state.learner.actor_params)},
                     ("actor",)) > 1e-4


def test_n_step_returns_and_weight_decay_change_the_update_and_stay_finite():
  env = TrackingProbe("constrained")
  base = _learner_after_update(UPDATE_CFG, env)
  for options in ({"n_step": 3}, {"n_step": 3, "update_passes": "batched"},
                  {"weight_decay": 0.1}):
    learner = _learner_after_update(UPDATE_CFG, env, **options)
    assert all(bool(jnp.all(jnp.isfinite(x))) for part in learner.values() for x in part), options
    assert _max_diff(base, learner, ("critic",)) > 1e-6, options
  mdp = _learner_after_update(UPDATE_CFG, TrackingProbe("mdp"), n_step=3)
  assert all(bool(jnp.all(jnp.isfinite(x))) for x in mdp["critic"])


def test_distributional_critics_train_the_same_in_batched_and_separate_passes():
  env = TrackingProbe("constrained")
  cfg = UPDATE_CFG.replace(critic_bins=21, critic_v_min=-20.0, critic_v_max=20.0)
  batched = _learner_after_update(cfg, env, update_passes="batched")
  assert all(bool(jnp.all(jnp.isfinite(x))) for part in batched.values() for x in part)
  assert _max_diff(batched, _learner_after_update(cfg, env, update_passes="separate")) < 1e-5
  assert _max_diff(batched, _learner_after_update(UPDATE_CFG, env), ("actor",)) > 1e-6
  from ctc_jax.sac.networks import networks_of
  networks = networks_of(cfg.sac, env.action_size)
  _, critic_params = networks.init(jax.random.PRNGKey(0), env.observation_size, env.action_size)
  obs, action = jnp.zeros((3, env.observation_size)), jnp.zeros((3, env.action_size))
  assert networks.critic_apply(critic_params, obs, action).shape == (2, 3, 21)
  q = networks.critic_q(critic_params, obs, action)
  assert q.shape == (2, 3) and bool(jnp.all((q > -20.0) & (q < 20.0)))
  with pytest.raises(ValueError, match="critic_bins >= 2 and finite critic_v_min < critic_v_max"):
    cfg.replace(critic_v_min=30.0).validate()


def test_layer_norm_networks_normalise_each_hidden_layer():
  from ctc_jax.sac.networks import make_networks
  networks = make_networks(3, (16, 8), (16, 8), actor_layer_norm=True, critic_layer_norm=True)
  actor_params, critic_params = networks.init(jax.random.PRNGKey(0), 5, 3)
  assert sum("LayerNorm" in name for name in actor_params["params"]["MLP_0"]) == 2
  assert sum("LayerNorm" in name for name in critic_params["params"]["VmapMLP_0"]) == 2
  obs = 100.0 * jax.random.normal(jax.random.PRNGKey(1), (7, 5))  # far from unit scale
  action = jax.random.normal(jax.random.PRNGKey(2), (7, 3))
  x = jnp.broadcast_to(jnp.concatenate([obs, action], -1), (2, 7, 8))
  np.testing.assert_allclose(networks.ensemble_apply(critic_params, x), networks.critic_apply(critic_params, obs, action),
                             rtol=1e-5, atol=1e-5)
  mean, _ = networks.actor_apply(actor_params, obs)
  assert float(jnp.max(jnp.abs(mean))) < 10.0  # normalised features: no output of the inputs' scale


def test_critic_ensemble_pass_is_the_critic_apply():
  from ctc_jax.sac.networks import make_networks
  networks = make_networks(3, (16, 16), (16, 16))
  _, critic_params = networks.init(jax.random.PRNGKey(0), 5, 3)
  obs, action = jax.random.normal(jax.random.PRNGKey(1), (7, 5)), jax.random.normal(jax.random.PRNGKey(2), (7, 3))
  x = jnp.broadcast_to(jnp.concatenate([obs, action], -1), (2, 7, 8))
  np.testing.assert_allclose(networks.ensemble_apply(critic_params, x), networks.critic_apply(critic_params, obs, action),
                             rtol=1e-5, atol=1e-6)
  # member e on its own input x[e]
  other = jax.random.normal(jax.random.PRNGKey(3), (7, 8))
  q = networks.ensemble_apply(critic_params, jnp.stack([x[0], other]))
  np.testing.assert_allclose(q[1], networks.critic_apply(critic_params, other[:, :5], other[:, 5:])[1],
                             rtol=1e-5, atol=1e-6)


def test_the_update_is_the_same_in_batched_and_separate_passes():
  """The joint loss's gradient in each network is that of its own loss, no more: with the critics
  fast (so that their step shows), one gradient of the sum trains what three separate ones do."""
  env = TrackingProbe("constrained")
  cfg = UPDATE_CFG.replace(critic_lr=0.05)
  batched = _learner_after_update(cfg, env, update_passes="batched")
  assert _max_diff(batched, _learner_after_update(cfg, env, update_passes="separate")) < 1e-5
  assert _max_diff(batched, _learner_after_update(UPDATE_CFG, env, update_passes="batched")) > 1e-4
  # auto: batched where launches bound the step, separate on a CPU
  assert (cfg.impl.resolved_update_passes("gpu"), cfg.impl.resolved_update_passes("cpu")) == ("batched", "separate")


def test_evaluate_runs_one_full_episode_per_env():
  env = TrackingProbe("constrained")
  init, _, _ = make_train(TINY, env)
  metrics = jax.jit(make_evaluate(TINY, env))(init(jax.random.PRNGKey(4)), jax.random.PRNGKey(5))
  assert float(metrics["eval_finished"]) == 1.0
  # The decision that crosses H ends the episode, so it may overrun H by at most one decision.
  assert float(metrics["eval_seconds"]) <= env.config.episode_seconds + env.config.decision_dt_max
  assert float(metrics["eval_decision_dt"]) == pytest.approx(
      float(metrics["eval_seconds"]) / float(metrics["eval_decisions"]), rel=0.3)


def test_env_chunk_steps_the_batch_a_chunk_at_a_time_with_the_same_result():
  """Training and evaluation with the batch stepped 2 envs at a time (``lax.map``) against one
  vmap: the same run to float32 round-off, and the chunked program does step in chunks."""
  env = TrackingProbe("constrained")
  runs, scans = {}, {}
  for chunk in (0, 2):
    cfg = TINY.replace(env_chunk=chunk)
    init, train_chunk, _ = make_train(cfg, env)
    state = init(jax.random.PRNGKey(6))
    scans[chunk] = str(jax.make_jaxpr(train_chunk)(state)).count(" scan[")
    state, metrics = jax.jit(train_chunk)(state)
    runs[chunk] = (state.env_state, metrics, jax.jit(make_evaluate(cfg, env))(state, jax.random.PRNGKey(7)))
  assert scans[2] > scans[0], scans  # the chunks' lax.map
  for a, b in zip(jax.tree.leaves(runs[0]), jax.tree.leaves(runs[2])):
    np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=1e-4, atol=1e-5)


def test_env_chunk_resolves_per_platform_and_bad_chunks_are_refused():
  auto = TrainConfig()
  assert [auto.impl.resolved_env_chunk(n, "cpu") for n in (16, 32, 36, 48, 100, 256, 97)] == [0, 0, 12, 16, 10, 16, 0]
  assert [auto.impl.resolved_env_chunk(n, "cpu", cpu_chunk=16) for n in (32, 256)] == [0, 16]
  assert [auto.impl.resolved_env_chunk(n, "cpu", cpu_chunk=8) for n in (16, 20, 32, 36, 256)] == [0, 5, 8, 6, 8]
  assert (envs.make("ant").cpu_env_chunk, envs.make("hopper").cpu_env_chunk) == (8, 16)
  assert auto.impl.resolved_env_chunk(256, "gpu") == 0 and auto.impl.resolved_env_chunk(256, "cpu", 2) == 0
  assert auto.impl.resolved_env_chunk(256, "cpu", backend="warp") == 0
  assert ImplConfig(env_chunk=0).resolved_env_chunk(256, "cpu") == 0
  assert ImplConfig(env_chunk=64).resolved_env_chunk(256, "gpu") == 64
  assert ImplConfig(env_chunk=64).resolved_env_chunk(16, "gpu") == 0  # a batch within one chunk
  with pytest.raises(ValueError, match="env_chunk must be >= 0"):
    TrainConfig.of(env_chunk=-1).validate()
  with pytest.raises(ValueError, match="env_chunk=3 does not divide num_envs=64"):
    TrainConfig.of(env_chunk=3, eval_envs=3).validate()
  with pytest.raises(ValueError, match="env_chunk=8 does not divide eval_envs=12"):
    TrainConfig.of(env_chunk=8, eval_envs=12).validate()
  with pytest.raises(ValueError, match="needs one device"):
    TrainConfig.of(env_chunk=8).validate(num_devices=2)
  with pytest.raises(ValueError, match="needs backend 'jax'"):
    ImplConfig(env_chunk=8).resolved_env_chunk(64, "gpu", backend="warp")


def test_invalid_sizes_raise_before_compiling():
  with pytest.raises(ValueError, match="less than one iteration"):
    make_train(TINY.replace(total_env_steps=3), TrackingProbe())
  with pytest.raises(ValueError, match="dual_estimator"):
    make_train(TINY.replace(dual_estimator="host"), TrackingProbe())


# -- learning on the probe ---------------------------------------------------------------------

LEARN = TrainConfig.of(num_envs=16, total_env_steps=16 * 500 * 4, iterations_per_chunk=500,
                       batch_size=128, updates_per_step=1, buffer_size=50_000, learning_starts=1000,
                       actor_hidden=(64, 64), critic_hidden=(64, 64), target_entropy=0.0,
                       actor_lr=1e-3, critic_lr=1e-3, alpha_lr=1e-3, dual_lr=1e-2, eval_envs=8,
                       train_budget_guard="off")  # the dual alone holds the budget here (the guard: test_budget_guard)


@pytest.fixture(scope="module")
def learned():
  """Trains constrained (dual on the decisions collected, and on replay states as Eq. 14) and ctc
  on the probe (same seed); returns chunk metrics and evals."""
  runs = {}
  for name, mode, config in (("constrained", "constrained", LEARN), ("ctc", "ctc", LEARN),
                             ("policy", "constrained", LEARN.replace(dual_estimator="policy"))):
    env = TrackingProbe(mode)
    init, _, train = make_train(config, env)
    evaluate = jax.jit(make_evaluate(LEARN, env))
    key = jax.random.PRNGKey(0)
    before = evaluate(init(key), jax.random.PRNGKey(1))
    state, metrics = jax.jit(train)(key)
    runs[name] = (jax.device_get(metrics), before, evaluate(state, jax.random.PRNGKey(1)))
  return runs


def test_sac_improves_return_on_probe(learned):
  metrics, before, after = learned["ctc"]
  # Random policy loses the target (~ -15); tracking pays up to H/Δ_ref = 40.
  assert float(after["eval_return"]) > float(before["eval_return"]) + 20.0
  # The constrained run trades reward for the budget; its training reward still rises, chunk after
  # chunk (seeds 0-2, batched or separate update passes: by 0.26-0.39 over the 4 chunks). (Its
  # deterministic eval return after 2000 iterations varies from -8 to +16 with the dual's gains:
  # one seed of the probe does not rank them.)
  reward = learned["constrained"][0]["reward"]
  assert np.all(np.diff(reward) > 0) and reward[-1] > reward[0] + 0.2, reward


@pytest.mark.parametrize("run", ["constrained", "policy"])
def test_constrained_mean_decision_time_ends_within_15_percent_of_target(learned, run):
  metrics, _, _ = learned[run]
  target = 0.1
  assert abs(metrics["decision_dt"][-1] - target) < 0.15 * target
  assert abs(metrics["episode_decision_dt_ema"][-1] - target) < 0.25 * target
  assert metrics["lam"][-1] > 0.05  # the constraint is active: the probe rewards finer δ


def test_unconstrained_ctc_drifts_toward_sim_dt_min(learned):
  ctc, _, _ = learned["ctc"]
  constrained, _, _ = learned["constrained"]
  assert ctc["decision_dt"][-1] < 0.8 * 0.1
  assert ctc["decision_dt"][-1] < ctc["decision_dt"][0] - 0.015
  assert ctc["episode_decisions"][-1] > 1.2 * constrained["episode_decisions"][-1]


# -- devices and the real env -----------------------------------------------------------------

MULTI_DEVICE_SCRIPT = textwrap.dedent("""
    import dataclasses, json, sys
    import jax, numpy as np
    from envs.probe import TrackingProbe
    from ctc_jax import TrainConfig, make_train, make_evaluate
    cfg = TrainConfig.of(num_envs=4, total_env_steps=4 * 20, iterations_per_chunk=20, batch_size=16,
                         updates_per_step=2, buffer_size=400, learning_starts=40,
                         actor_hidden=(16, 16), critic_hidden=(16, 16), eval_envs=4)
    env = TrackingProbe("constrained")
    init, train_chunk, _ = make_train(cfg, env)
    state, metrics = jax.jit(train_chunk)(init(jax.random.PRNGKey(0)))
    ev = jax.jit(make_evaluate(cfg, env))(state, jax.random.PRNGKey(1))
    # the other form of the update (one joint gradient) and n-step windows across the shards
    other = cfg.replace(update_passes="batched", n_step=3)
    init_f, chunk_f, _ = make_train(other, env)
    state_f, metrics_f = jax.jit(chunk_f)(init_f(jax.random.PRNGKey(0)))
    try:
        make_train(cfg.replace(num_envs=3, total_env_steps=60), env)
        raised = ""
    except ValueError as e:
        raised = str(e)
    print(json.dumps({
        "devices": jax.device_count(),
        "obs_devices": len(state.env_state.obs.sharding.device_set),
        "buffer_devices": len(state.buffer.data.obs.sharding.device_set),
        "obs_shape": list(state.env_state.obs.shape),
        "finite": bool(all(np.isfinite(float(m[k])) for k in
                           ("critic_loss", "actor_loss", "reward", "lam") for m in (metrics, metrics_f))
                       and np.isfinite(float(ev["eval_return"]))),
        "grad_steps": [int(state.grad_steps), int(state_f.grad_steps)],
        "raised": raised}))
""")


def test_two_forced_cpu_devices_shard_and_stay_finite():
  env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
         "JAX_PLATFORMS": "cpu"}
  out = subprocess.run([sys.executable, "-c", MULTI_DEVICE_SCRIPT], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=300)
  assert out.returncode == 0, out.stderr[-3000:]
  result = json.loads(out.stdout.strip().splitlines()[-1])
  assert result["devices"] == 2 and result["obs_devices"] == 2 and result["buffer_devices"] == 2
  assert result["obs_shape"] == [4, 4] and result["finite"]
  # G = 2 steps in each iteration whose collection brings env_steps to >= 40: the last 11 of 20
  assert result["grad_steps"] == [11 * 2] * 2
  assert "does not divide over 2 devices" in result["raised"]


def test_deterministic_envs_act_with_the_deployed_policy_and_feed_the_dual():
  from ctc_jax import normalizer as obs_norm
  from ctc_jax.sac.networks import make_networks
  env = TrackingProbe("constrained")
  # the same config as tests/sac/test_budget_guard.py's (one compilation for both)
  cfg = TINY.replace(learning_starts=0, deterministic_envs=2)
  init, train_chunk, _ = make_train(cfg, env)
  state0 = init(jax.random.PRNGKey(6))
  state, metrics = jax.jit(train_chunk)(state0)
  # The first stored transition of the last two envs is tanh(mean) of the initial actor.
  normalizer = obs_norm.update(state0.normalizer, state0.env_state.obs)
  mean, _ = make_networks(env.action_size, cfg.sac.actor_hidden, cfg.sac.critic_hidden).actor_apply(
      state0.learner.actor_params, obs_norm.normalize(normalizer, state0.env_state.obs))
  stored, deployed = np.asarray(state.buffer.data.action[0]), np.tanh(np.asarray(mean))
  np.testing.assert_allclose(stored[2:, :-1], deployed[2:, :-1], atol=1e-6)  # torques: tanh(mean)
  assert np.all(stored[2:, -1] >= deployed[2:, -1] - 1e-6)  # the time action: the budget guard only lengthens
  assert np.abs(stored[:2] - deployed[:2]).max() > 1e-3  # the others sample
  assert np.isfinite(float(metrics["deterministic_decision_dt"]))
  assert float(metrics["pooled_deterministic_decision_dt"]) != float(metrics["pooled_decision_dt"])
