"""Figs. 3 and 5 (Hopper, constrained): what the learned timestep δ does over an episode.

Rolls out one deterministic episode per trained seed (policies saved by ``train_modes.py``) and
records, for every decision, the δ the policy chose, and the state it chose it in: torso height
(qpos[1]), vertical velocity (qvel[1]) and whether the foot touches the floor.

  Fig. 3: δ, torso height and foot contact against physical time (first seed);
  Fig. 5: δ against torso height and against vertical velocity (all seeds).

    python experiments/fig3_fig5.py --tag gpu
Writes results/fig3_<tag>.png, results/fig5_<tag>.png and results/fig3_fig5_<tag>.csv.
"""

from __future__ import annotations

import csv
import dataclasses
import os
import sys

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np
import tyro

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import envs  # noqa: E402
from ctc_jax import normalizer as obs_norm  # noqa: E402
from ctc_jax.networks import deterministic_action, make_networks  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def load_policies(path: str):
  """(normalizer, actor_params), each with a leading seed axis."""
  raw = flax.serialization.msgpack_restore(open(path, "rb").read())
  return obs_norm.NormalizerState(**raw["normalizer"]), raw["actor_params"]


def foot_on_floor(env, data) -> jax.Array:
  return env.task.in_contact(data, "floor", "foot_geom")


def rollout(env, hidden, normalizer, actor_params, key):
  """One deterministic episode; per-decision arrays, ``alive`` marks decisions of that episode."""
  networks = make_networks(env.action_size, hidden, hidden)

  def decision(carry, _):
    state, alive = carry
    obs = obs_norm.normalize(normalizer, state.obs)
    mean, _ = networks.actor_apply(actor_params, obs.astype(jnp.float32))
    action = deterministic_action(mean)
    record = {"time": state.episode.seconds, "height": state.data.qpos[1], "vz": state.data.qvel[1],
              "contact": foot_on_floor(env, state.data), "sim_dt": env.sim_dt(action), "alive": alive}
    state = env.step(state, action)
    return (state, alive & ~state.done), record

  state = env.reset(key)
  _, records = jax.lax.scan(decision, (state, jnp.array(True)), None, length=env.config.max_decisions)
  return records


@dataclasses.dataclass(frozen=True)
class Args:
  tag: str = "gpu"
  """Which run: results/policy_hopper_constrained_<tag>.msgpack."""
  hidden: tuple[int, ...] = (256, 256)
  """Hidden layer sizes of the saved actor."""


def main(argv=None):
  a = tyro.cli(Args, args=argv, description=__doc__)
  path = os.path.join(RESULTS, f"policy_hopper_constrained_{a.tag}.msgpack")
  if not os.path.exists(path):
    sys.exit(f"{path} is missing; run experiments/train_modes.py --env hopper --tag {a.tag}")
  env = envs.make("hopper", mode="constrained")
  normalizer, actor_params = load_policies(path)
  seeds = int(np.asarray(normalizer.count).shape[0])
  run = jax.jit(jax.vmap(lambda n, p, k: rollout(env, tuple(a.hidden), n, p, k)))
  rec = jax.device_get(run(normalizer, actor_params, jax.random.split(jax.random.PRNGKey(7), seeds)))

  out_csv = os.path.join(RESULTS, f"fig3_fig5_{a.tag}.csv")
  with open(out_csv, "w", newline="") as f:
    w = csv.writer(f)
    w.writerow(["seed", "decision", "time", "sim_dt", "height", "vz", "contact"])
    for s in range(seeds):
      for t in np.flatnonzero(rec["alive"][s]):
        w.writerow([s, t] + [f"{rec[k][s, t]:.6g}" for k in ("time", "sim_dt", "height", "vz")]
                   + [int(rec["contact"][s, t])])
  draw(rec, a.tag, seeds)
  print(out_csv)


def draw(rec, tag, seeds):
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  alive = rec["alive"][0]
  t, dt_ms = rec["time"][0][alive], 1e3 * rec["sim_dt"][0][alive]
  fig, ax = plt.subplots(3, 1, figsize=(9, 6), sharex=True)
  ax[0].plot(t, dt_ms, lw=0.8)
  ax[0].set_ylabel("δ (ms)")
  ax[1].plot(t, rec["height"][0][alive], lw=0.8, color="tab:green")
  ax[1].set_ylabel("torso height (m)")
  ax[2].fill_between(t, 0, rec["contact"][0][alive].astype(float), step="post", color="tab:red", alpha=0.5)
  ax[2].set_ylabel("foot contact")
  ax[2].set_xlabel("physical time (s)")
  fig.suptitle(f"Fig. 3: Hopper (constrained), learned δ over one episode, seed 0 [{tag}]", fontsize=10)
  fig.tight_layout()
  fig.savefig(os.path.join(RESULTS, f"fig3_{tag}.png"), dpi=110)
  plt.close(fig)

  fig, ax = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
  for s in range(seeds):
    m = rec["alive"][s]
    contact = rec["contact"][s][m]
    for on, marker in ((False, "."), (True, "x")):
      sel = contact == on
      ax[0].scatter(rec["height"][s][m][sel], 1e3 * rec["sim_dt"][s][m][sel], s=4, marker=marker,
                    label=f"seed {s}, {'contact' if on else 'flight'}")
      ax[1].scatter(rec["vz"][s][m][sel], 1e3 * rec["sim_dt"][s][m][sel], s=4, marker=marker)
  ax[0].set_xlabel("torso height (m)")
  ax[1].set_xlabel("vertical velocity (m/s)")
  ax[0].set_ylabel("δ (ms)")
  ax[0].legend(fontsize=7, markerscale=3)
  fig.suptitle(f"Fig. 5: Hopper (constrained), δ against the state it was chosen in [{tag}]", fontsize=10)
  fig.tight_layout()
  fig.savefig(os.path.join(RESULTS, f"fig5_{tag}.png"), dpi=110)
  plt.close(fig)


if __name__ == "__main__":
  main()
