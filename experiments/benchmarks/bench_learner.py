"""The learner alone: gradient steps/s of our SAC update against Brax's, replay pre-filled, no env.

Both sides run, per timed call, ``--updates-per-step`` (G) SGD steps of ``--batch-size``
transitions drawn from a full replay of ``--buffer-size`` random transitions of the env's shapes
(``mdp`` mode: observation and action sizes only; no physics runs). One SGD step is the same set
of updates in both: twin critics, actor, temperature and the Polyak target (ours also skips the dual
statically in ``mdp`` mode), 2×256 ReLU networks, Adam 3e-4, observation normalisation with frozen
statistics.

- ``ours``: ``ctc_jax.sac.train.make_update`` (the G gradient steps of one iteration, as train_chunk runs
  them), jitted with the state donated, under TrainConfig's defaults; the ``ours_*`` variants set
  the speed knobs that compute the same update (``learner_unroll``, ``update_passes``; ``VARIANTS``).
- ``brax``: Brax 0.14's SAC update assembled from its public pieces the way its ``train.py``
  assembles it (``make_sac_networks``, ``sac_losses.make_losses``, ``gradients.gradient_update_fn``,
  ``UniformSamplingQueue``): one sample of ``batch_size·G`` transitions, then a ``lax.scan`` of
  the alpha, critic and actor updates and the Polyak average, jitted with the state donated.

Each program runs once untimed (compile and warm-up); then the programs are called in turn, one
call each per round, until each has ``--min-seconds`` timed (at least 3 calls), so that a shared
machine's drifts hit both alike. Rates are means over the timed calls; ``*_best`` uses the fastest.
With ``--calls-per-sync K`` a timed "call" is K calls dispatched back to back and one wait for the
last: the host's work per call (dispatching the state's leaves, waiting for the result) then
overlaps the calls in flight, as in training, where one chunk call runs many iterations.

    python experiments/benchmarks/bench_learner.py                       # CPU: G = 16
    python experiments/benchmarks/bench_learner.py --updates-per-step 64 --out experiments/results/bench_learner_gpu_<card>.json
"""

from __future__ import annotations

import dataclasses
import pathlib
import platform
from typing import Literal, Optional

import jax
import jax.numpy as jnp

import envs  # noqa: E402
from ctc_jax import TrainConfig  # noqa: E402
from ctc_jax.cli import cli  # noqa: E402
from ctc_jax.run.logger import write_json  # noqa: E402
from ctc_jax.run.pacing import timed  # noqa: E402
from ctc_jax.sac.train import make_update  # noqa: E402


@dataclasses.dataclass
class Args:
  env: Literal[envs.ENV_NAMES] = "hopper"
  batch_size: int = 256
  updates_per_step: int = 16
  """G: SGD steps per timed call."""
  buffer_size: int = 2**20
  num_envs: int = 256
  """Replay columns of ours (one ring per env); Brax's replay is one queue."""
  hidden: tuple[int, ...] = (256, 256)
  min_seconds: float = 5.0
  calls_per_sync: int = 1
  """Calls dispatched back to back per timed unit, with one wait for the last (1: every call
  waited for)."""
  which: tuple[str, ...] = ("ours", "brax")
  """``brax`` or one of ``VARIANTS``: ``ours`` (TrainConfig's defaults), ``ours_unroll<k>``
  (``learner_unroll=k``), ``ours_batched`` / ``ours_separate`` (``update_passes``)."""
  seed: int = 0
  out: Optional[str] = None


def _random_like(key, tree):
  leaves, treedef = jax.tree.flatten(tree)
  keys = jax.random.split(key, len(leaves))
  return treedef.unflatten([jax.random.uniform(k, x.shape, x.dtype, -1.0, 1.0) for k, x in zip(keys, leaves)])


def warm(call, carry):
  """Compiles and runs ``call`` once; returns (carry, seconds)."""
  carry = jax.tree.map(jnp.copy, carry)  # no two leaves share a buffer (target = online at init)
  return timed(call, carry)


def time_interleaved(programs: dict, a: Args) -> dict:
  """Calls the programs in turn (one call each per round) until each has ``--min-seconds``
  timed and at least 3 calls, so a shared machine's drifts hit all of them alike."""
  carries, first = {}, {}
  for name, (call, carry, _) in programs.items():
    carries[name], first[name] = warm(call, carry)
  per_unit = {name: [] for name in programs}  # seconds of each timed unit of k calls
  k = a.calls_per_sync

  def in_flight(call, carry):  # k calls dispatched back to back; timed() waits for the last
    for _ in range(k):
      carry = call(carry)
    return carry

  while min(sum(v) for v in per_unit.values()) < a.min_seconds or min(map(len, per_unit.values())) < 3:
    for name, (call, _, _) in programs.items():
      carries[name], seconds = timed(in_flight, call, carries[name])
      per_unit[name].append(seconds)
  out = {}
  for name, (_, _, steps) in programs.items():
    units = per_unit[name]
    out[name] = {"grad_steps_per_s": steps * k * len(units) / sum(units),
                 "grad_steps_per_s_best": steps * k / min(units), "calls": len(units) * k,
                 "seconds": sum(units), "first_call_s": first[name],
                 "finite": bool(all(jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(carries[name][-1])))}
  return out


VARIANTS = {"ours": {},
            **{f"ours_unroll{k}": {"learner_unroll": k} for k in (2, 4, 8)},
            "ours_batched": {"update_passes": "batched"}, "ours_separate": {"update_passes": "separate"}}


def learner_config(a: Args, **overrides) -> TrainConfig:
  """Our learner's settings for ``a``: one iteration of G steps per call, learning from the start."""
  return TrainConfig.of(**overrides, num_envs=a.num_envs, batch_size=a.batch_size, updates_per_step=a.updates_per_step,
                        buffer_size=a.buffer_size, actor_hidden=a.hidden, critic_hidden=a.hidden,
                        total_env_steps=a.num_envs, iterations_per_chunk=1, learning_starts=0,
                        seed=a.seed)


def ours(a: Args, env, **overrides):
  """(jitted call, carry, gradient steps per call) of our learner."""
  init, update = make_update(learner_config(a, **overrides), env, devices=[jax.devices()[0]])
  ts = jax.jit(init)(jax.random.PRNGKey(a.seed))  # jitted: the types a call returns
  buffer = ts.buffer
  data = _random_like(jax.random.PRNGKey(a.seed + 1), buffer.data)
  data = data.replace(terminal=jnp.zeros_like(data.terminal),
                      decision_dt=jnp.full_like(data.decision_dt, env.config.decision_dt_ori))
  slots = jax.tree.leaves(buffer.data)[0].shape[0]
  ts = ts.replace(buffer=buffer.replace(data=data, count=jnp.full_like(buffer.count, slots)))

  def call(carry):
    ts, key, _ = carry
    key, key_update = jax.random.split(key)
    ts, metrics = update(ts, key_update)
    return ts, key, metrics

  call = jax.jit(call, donate_argnums=0)
  metrics0 = jax.eval_shape(lambda ts: update(ts, jax.random.PRNGKey(0))[1], ts)
  zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), metrics0)
  return call, (ts, jax.random.PRNGKey(a.seed + 2), zeros), a.updates_per_step


def brax(a: Args, env):
  """(jitted call, carry, gradient steps per call) of Brax's SAC update."""
  import optax
  from brax.training import gradients, replay_buffers
  from brax.training.acme import running_statistics, specs
  from brax.training.agents.sac import losses as sac_losses
  from brax.training.agents.sac import networks as sac_networks
  from brax.training.types import Transition

  obs_size, act_size, g = env.observation_size, env.action_size, a.updates_per_step
  net = sac_networks.make_sac_networks(obs_size, act_size, running_statistics.normalize,
                                       hidden_layer_sizes=a.hidden)
  alpha_opt, policy_opt, q_opt = optax.adam(3e-4), optax.adam(3e-4), optax.adam(3e-4)
  alpha_loss, critic_loss, actor_loss = sac_losses.make_losses(net, reward_scaling=1.0,
                                                               discounting=0.99, action_size=act_size)
  alpha_update = gradients.gradient_update_fn(alpha_loss, alpha_opt, pmap_axis_name=None)
  critic_update = gradients.gradient_update_fn(critic_loss, q_opt, pmap_axis_name=None)
  actor_update = gradients.gradient_update_fn(actor_loss, policy_opt, pmap_axis_name=None)
  example = Transition(observation=jnp.zeros((obs_size,)), action=jnp.zeros((act_size,)),
                       reward=0.0, discount=0.0, next_observation=jnp.zeros((obs_size,)),
                       extras={"state_extras": {"truncation": 0.0}, "policy_extras": {}})
  queue = replay_buffers.UniformSamplingQueue(a.buffer_size, example, a.batch_size * g)
  key_p, key_q, key_buf, key_data = jax.random.split(jax.random.PRNGKey(a.seed), 4)
  buffer = queue.init(key_buf)
  fill = _random_like(key_data, jax.tree.map(lambda x: jnp.zeros((a.buffer_size,) + jnp.shape(x)), example))
  buffer = queue.insert(buffer, fill._replace(discount=jnp.ones_like(fill.discount)))
  policy_params, q_params = net.policy_network.init(key_p), net.q_network.init(key_q)
  log_alpha = jnp.zeros((), jnp.float32)
  params = {"policy": policy_params, "q": q_params, "target_q": q_params, "log_alpha": log_alpha,
            "policy_opt": policy_opt.init(policy_params), "q_opt": q_opt.init(q_params),
            "alpha_opt": alpha_opt.init(log_alpha),
            "normalizer": running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32")))}

  def sgd_step(carry, transitions):
    p, key = carry
    key, k_alpha, k_critic, k_actor = jax.random.split(key, 4)
    a_loss, log_alpha, alpha_state = alpha_update(p["log_alpha"], p["policy"], p["normalizer"], transitions,
                                                  k_alpha, optimizer_state=p["alpha_opt"])
    alpha = jnp.exp(p["log_alpha"])
    c_loss, q, q_state = critic_update(p["q"], p["policy"], p["normalizer"], p["target_q"], alpha, transitions,
                                       k_critic, optimizer_state=p["q_opt"])
    pi_loss, policy, policy_state = actor_update(p["policy"], p["normalizer"], p["q"], alpha, transitions,
                                                 k_actor, optimizer_state=p["policy_opt"])
    target_q = jax.tree.map(lambda t, s: t * (1 - 0.005) + s * 0.005, p["target_q"], q)
    p = {**p, "policy": policy, "q": q, "target_q": target_q, "log_alpha": log_alpha,
         "policy_opt": policy_state, "q_opt": q_state, "alpha_opt": alpha_state}
    return (p, key), {"critic_loss": c_loss, "actor_loss": pi_loss, "alpha_loss": a_loss}

  def call(carry):
    p, buffer, key, _ = carry
    key, key_sgd = jax.random.split(key)
    buffer, transitions = queue.sample(buffer)
    transitions = jax.tree.map(lambda x: x.reshape((g, -1) + x.shape[1:]), transitions)
    (p, _), metrics = jax.lax.scan(sgd_step, (p, key_sgd), transitions)
    return p, buffer, key, jax.tree.map(jnp.mean, metrics)

  zeros = {"critic_loss": jnp.zeros(()), "actor_loss": jnp.zeros(()), "alpha_loss": jnp.zeros(())}
  return jax.jit(call, donate_argnums=0), (params, buffer, jax.random.PRNGKey(a.seed + 2), zeros), g


def build_programs(a: Args, env, which, script: str = "bench_learner.py") -> dict:
  """{name: (jitted call, carry, gradient steps per call)} for ``which``; unknown names refused."""
  unknown = [name for name in which if name != "brax" and name not in VARIANTS]
  if unknown:
    raise SystemExit(f"{script}: error: unknown --which {unknown}; choose from brax, {', '.join(VARIANTS)}")
  return {name: brax(a, env) if name == "brax" else ours(a, env, **VARIANTS[name]) for name in which}


def main(argv=None) -> dict:
  a = cli(Args, args=argv, description=__doc__)
  if a.calls_per_sync < 1:
    raise SystemExit(f"bench_learner.py: error: --calls-per-sync must be >= 1, got {a.calls_per_sync}")
  env = envs.make(a.env, mode="mdp")
  result = {"args": dataclasses.asdict(a), "device_kind": jax.devices()[0].device_kind,
            "platform": jax.default_backend(), "machine": platform.machine(), "jax": jax.__version__,
            "observation_size": env.observation_size, "action_size": env.action_size}
  result.update(time_interleaved(build_programs(a, env, a.which), a))
  for name in a.which:
    print(f"{name}: {result[name]['grad_steps_per_s']:.1f} grad steps/s "
          f"(fastest call {result[name]['grad_steps_per_s_best']:.1f}; first call {result[name]['first_call_s']:.1f} s)",
          flush=True)
  for name in (n for n in a.which if n != "brax" and "brax" in a.which):
    ratio = result[name]["grad_steps_per_s"] / result["brax"]["grad_steps_per_s"]
    best = result[name]["grad_steps_per_s_best"] / result["brax"]["grad_steps_per_s_best"]
    result[f"{name}_over_brax"], result[f"{name}_over_brax_best"] = ratio, best
    print(f"{name} / brax: {ratio:.2f}x (fastest calls {best:.2f}x) on {result['device_kind']}", flush=True)
  if a.out:
    write_json(pathlib.Path(a.out), result)
  return result


if __name__ == "__main__":
  main()
