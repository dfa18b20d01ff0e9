"""Figs. 3 and 5 (Hopper, constrained): what the learned timestep δ does over an episode.

Rolls out one deterministic episode per trained seed (policies saved by ``train_modes.py``) and
records, for every decision, the δ the policy chose, and the state it chose it in: torso height
(qpos[1]), vertical velocity (qvel[1]) and whether the foot touches the floor.

  Fig. 3: δ, torso height and foot contact against physical time (first seed);
  Fig. 5: δ against torso height and against vertical velocity (all seeds).

    python experiments/paper/fig3_fig5.py --tag gpu [--episodes 32]
    python experiments/paper/fig3_fig5.py --pool gpu gpu_s345 --name gpu_6seeds   # the seeds of two runs
Writes results/fig3_<tag>.png, results/fig5_<tag>.png and results/fig3_fig5_<tag>.csv (the first
episode of each seed) and, with --episodes K, results/fig3_fig5_stats_<tag>.json from K further
episodes per seed. Per seed: the mean δ in contact and in flight per episode, and their difference
with a two-sided Wilcoxon signed-rank test over episodes (the unit: decisions within an episode
are not independent). Over seeds: a two-sided sign test on the seeds' mean differences (3 seeds
cannot reach p < 0.05) and, from 6 seeds, a Wilcoxon signed-rank test; ``--pool`` pools the seeds
of several runs. The same again over each episode's steady phase (``steady_phase``), and per seed
the rank correlation of episode length with the episode's difference.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import sys
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

import envs  # noqa: E402
from ctc_jax import EnvSpec, TrainConfig, make_policy  # noqa: E402
from ctc_jax.cli import cli  # noqa: E402
from ctc_jax.saved import load_policy  # noqa: E402

RESULTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results")


def foot_on_floor(env, data) -> jax.Array:
  return env.task.in_contact(data, "floor", "foot_geom")


def rollout(env, hidden, normalizer, actor_params, key):
  """One deterministic episode; per-decision arrays, ``alive`` marks decisions of that episode."""
  # the learned policy's own tanh-mean action: λ off, so no budget guard lengthens its decisions
  config = TrainConfig.of(actor_hidden=hidden, critic_hidden=hidden, constrained=False, eval_time_action="tanh_mean")
  policy = make_policy(config, EnvSpec.of(config, env))
  params = {"normalizer": normalizer, "actor_params": actor_params}

  def decision(carry, _):
    state, alive = carry
    action, _ = policy(params, state.obs)
    record = {"time": state.episode.seconds, "height": state.data.qpos[1], "vz": state.data.qvel[1],
              "contact": foot_on_floor(env, state.data), "sim_dt": env.sim_dt(action), "alive": alive}
    state = env.step(state, action)
    return (state, alive & ~state.done), record

  state = env.reset(key)
  _, records = jax.lax.scan(decision, (state, jnp.array(True)), None, length=env.config.max_decisions)
  return records


def contact_stats(sim_dt, contact, alive) -> dict:
  """Per (seed, episode): mean δ in contact and in flight (NaN where an episode has none) and the
  decisions of each; per seed, the paired difference over its episodes with a Wilcoxon test; over
  seeds, a two-sided sign test on the per-seed mean differences."""
  sim_dt, contact, alive = (np.asarray(x) for x in (sim_dt, contact, alive))
  on, off = alive & contact, alive & ~contact
  mean = lambda m: np.where(m.sum(-1) > 0, (sim_dt * m).sum(-1) / np.maximum(m.sum(-1), 1), np.nan)
  in_contact, in_flight = mean(on), mean(off)
  per_seed = []
  for s in range(sim_dt.shape[0]):
    d = (in_contact[s] - in_flight[s])[np.isfinite(in_contact[s] - in_flight[s])]
    p = float(stats.wilcoxon(d).pvalue) if len(d) >= 6 and np.any(d != 0) else float("nan")
    per_seed.append({"seed": s, "episodes_with_both": int(len(d)),
                     "mean_contact_ms": float(1e3 * np.nanmean(in_contact[s])),
                     "mean_flight_ms": float(1e3 * np.nanmean(in_flight[s])),
                     "difference_ms": float(1e3 * d.mean()) if len(d) else float("nan"),
                     "difference_sd_ms": float(1e3 * d.std(ddof=1)) if len(d) > 1 else float("nan"),
                     "longer_in_contact": int((d > 0).sum()), "wilcoxon_p": p})
  return {"per_episode": {"contact_ms": np.round(1e3 * in_contact, 4).tolist(),
                          "flight_ms": np.round(1e3 * in_flight, 4).tolist(),
                          "contact_decisions": on.sum(-1).tolist(), "flight_decisions": off.sum(-1).tolist()},
          "per_seed": per_seed, "over_seeds": over_seeds([r["difference_ms"] for r in per_seed])}


def over_seeds(differences) -> dict:
  """Over seeds (a seed's mean contact − flight difference is one unit): how many are positive, a
  two-sided sign test, and from 6 seeds on a two-sided Wilcoxon signed-rank test of the means."""
  diffs = [x for x in differences if np.isfinite(x)]
  positive = sum(x > 0 for x in diffs)
  sign_p = float(stats.binomtest(positive, len(diffs)).pvalue) if diffs else float("nan")
  wilcoxon_p = float(stats.wilcoxon(diffs).pvalue) if len(diffs) >= 6 else float("nan")
  return {"seeds": len(diffs), "longer_in_contact": int(positive), "sign_test_p": sign_p,
          "wilcoxon_p": wilcoxon_p}


def pool_stats(tags, name: str, results: str = RESULTS) -> dict:
  """The seeds of several runs' statistics files (``fig3_fig5_stats_<tag>.json``, each written with
  --episodes) as one set of policies: their per-seed rows and the tests over all the seeds, whole
  episodes and each steady phase; written to ``fig3_fig5_stats_<name>.json``."""
  runs = []
  for tag in tags:
    path = os.path.join(results, f"fig3_fig5_stats_{tag}.json")
    if not os.path.exists(path):
      sys.exit(f"{path} is missing; run experiments/paper/fig3_fig5.py --tag {tag} --episodes K first")
    with open(path) as f:
      runs.append(json.load(f))
  if len({r["episodes"] for r in runs}) > 1:
    sys.exit(f"the runs have different episodes per seed ({[r['episodes'] for r in runs]}); pool like with like")
  rows = [{**row, "tag": tag} for tag, r in zip(tags, runs) for row in r["per_seed"]]
  # steady phases pooled at the windows every run has (files written before them have none)
  phases = [{p["window_seconds"]: p for p in r.get("steady_phase", [])} for r in runs]
  windows = [w for w in STEADY_WINDOWS if all(w in by_window for by_window in phases)]
  out = {"name": name, "tags": list(tags), "episodes": runs[0]["episodes"],
         "devices": {tag: r["device"] for tag, r in zip(tags, runs)}, "per_seed": rows,
         "over_seeds": over_seeds([row["difference_ms"] for row in rows]),
         "steady_phase": [{"window_seconds": w,
                           "per_seed": [{**row, "tag": tag} for tag, by_window in zip(tags, phases)
                                        for row in by_window[w]["per_seed"]]}
                          for w in windows]}
  for phase in out["steady_phase"]:
    phase["over_seeds"] = over_seeds([row["difference_ms"] for row in phase["per_seed"]])
  path = os.path.join(results, f"fig3_fig5_stats_{name}.json")
  with open(path, "w") as f:
    json.dump(out, f, indent=1)
  for label, o in [("whole episodes", out["over_seeds"])] + [
      (f"{p['window_seconds']:g} s trimmed", p["over_seeds"]) for p in out["steady_phase"]]:
    print(f"{label}: {o['longer_in_contact']} of {o['seeds']} seeds longer in contact, sign test p = "
          f"{o['sign_test_p']:.2g}, Wilcoxon over the seed means p = {o['wilcoxon_p']:.2g}", flush=True)
  print(path, flush=True)
  return out


# The steady phase of an episode: decisions after its first ``window`` seconds (the start from
# rest) and, where it fell, before its last ``window`` seconds (the fall). Chosen after seeing that
# the seed whose episodes reach the horizon shows no difference over whole episodes: a post-hoc
# check of whether the whole-episode difference comes from the start or the fall, at two windows.
STEADY_WINDOWS = (0.5, 1.0)


def reached_horizon(ends, horizon: float) -> np.ndarray:
  """Per episode, whether it lasted to the ``horizon`` (truncated, not fallen)."""
  return np.asarray(ends) >= horizon - 1e-3


def steady_phase(time, alive, ends, horizon: float, window: float) -> np.ndarray:
  """Mask (seeds, episodes, decisions) of ``alive`` decisions in the steady phase; ``ends`` the
  episodes' lengths in seconds (an episode that reaches ``horizon`` did not fall)."""
  time, alive, ends = np.asarray(time), np.asarray(alive), np.asarray(ends)
  fell = ~reached_horizon(ends, horizon)
  before_fall = np.where(fell[..., None], time < ends[..., None] - window, True)
  return alive & (time >= window) & before_fall


def length_correlation(ends, per_episode: dict) -> list[dict]:
  """Per seed, Spearman's rank correlation of episode length with the episode's contact − flight."""
  out = []
  for seconds, c, f in zip(np.asarray(ends), per_episode["contact_ms"], per_episode["flight_ms"]):
    d = np.asarray(c) - np.asarray(f)
    ok = np.isfinite(d)
    r = stats.spearmanr(seconds[ok], d[ok]) if ok.sum() >= 3 else None
    out.append({"rho": float(r.statistic) if r else float("nan"), "p": float(r.pvalue) if r else float("nan")})
  return out


def _print_stats(out: dict, label: str) -> None:
  for r in out["per_seed"]:
    print(f"{label}seed {r['seed']}: contact {r['mean_contact_ms']:.2f} ms, flight {r['mean_flight_ms']:.2f} ms, "
          f"difference {r['difference_ms']:+.2f} ± {r['difference_sd_ms']:.2f} ms over "
          f"{r['episodes_with_both']} episodes ({r['longer_in_contact']} longer in contact), "
          f"Wilcoxon p = {r['wilcoxon_p']:.2g}" + (f"; episodes last {r['mean_episode_seconds']:.2f} s, "
          f"{r['episodes_to_the_horizon']} to the horizon, Spearman ρ(length, difference) = "
          f"{r['length_vs_difference']['rho']:+.2f} (p = {r['length_vs_difference']['p']:.2g})"
          if "mean_episode_seconds" in r else ""), flush=True)
  o = out["over_seeds"]
  print(f"{label}over seeds: {o['longer_in_contact']} of {o['seeds']} longer in contact, sign test p = "
        f"{o['sign_test_p']:.2g}" + (f", Wilcoxon p = {o['wilcoxon_p']:.2g}" if np.isfinite(o["wilcoxon_p"]) else ""),
        flush=True)


def write_stats(rec, tag: str, path: str, frame_skip: int, horizon: float) -> None:
  out = {"tag": tag, "episodes": int(rec["alive"].shape[1]), "physics": "exact",
         "action": "tanh(mean), no budget guard", "device": jax.devices()[0].device_kind,
         **contact_stats(rec["sim_dt"], rec["contact"], rec["alive"])}
  ends = np.where(rec["alive"], rec["time"] + frame_skip * rec["sim_dt"], 0.0).max(-1)  # (seeds, episodes)
  out["per_episode"]["seconds"] = np.round(ends, 4).tolist()
  for r, seconds, corr in zip(out["per_seed"], ends, length_correlation(ends, out["per_episode"])):
    r["mean_episode_seconds"] = float(seconds.mean())
    r["episodes_to_the_horizon"] = int(reached_horizon(seconds, horizon).sum())
    r["length_vs_difference"] = corr
  out["steady_phase"] = [
      {"window_seconds": w, "rule": "decisions after the first window and, in an episode that fell, before its last",
       **contact_stats(rec["sim_dt"], rec["contact"], steady_phase(rec["time"], rec["alive"], ends, horizon, w))}
      for w in STEADY_WINDOWS]
  with open(path, "w") as f:
    json.dump(out, f, indent=1)
  _print_stats(out, "")
  for phase in out["steady_phase"]:
    _print_stats(phase, f"steady phase ({phase['window_seconds']:g} s trimmed): ")
  print(path, flush=True)


@dataclasses.dataclass(frozen=True)
class Args:
  tag: str = "gpu"
  """Which run: results/policy_hopper_constrained_<tag>.msgpack."""
  hidden: tuple[int, ...] = (256, 256)
  """Hidden layer sizes of the saved actor."""
  episodes: int = 0
  """Further deterministic episodes per seed for the statistics, other than the figures' (0: none,
  as before)."""
  pool: tuple[str, ...] = ()
  """Instead of rolling out: the tags whose statistics files (each written with --episodes) are
  pooled into one set of seeds, written as fig3_fig5_stats_<name>.json."""
  name: Optional[str] = None
  """The pooled file's name (with --pool; default the tags joined by '+')."""


def main(argv=None):
  a = cli(Args, args=argv, description=__doc__)
  if a.pool:
    pool_stats(a.pool, a.name or "+".join(a.pool))
    return
  if a.episodes < 0:
    sys.exit(f"episodes must be >= 0, got {a.episodes}")
  path = os.path.join(RESULTS, f"policy_hopper_constrained_{a.tag}.msgpack")
  if not os.path.exists(path):
    sys.exit(f"{path} is missing; run experiments/paper/train_modes.py --env hopper --tag {a.tag}")
  env = envs.make("hopper", mode="constrained")
  policy = load_policy(path)  # seeds on a leading axis
  normalizer, actor_params = policy["normalizer"], policy["actor_params"]
  seeds = int(np.asarray(normalizer.count).shape[0])
  one = lambda n, p, k: rollout(env, tuple(a.hidden), n, p, k)
  keys = jax.random.split(jax.random.PRNGKey(7), seeds)
  rec = jax.device_get(jax.jit(jax.vmap(one))(normalizer, actor_params, keys))
  if a.episodes:
    further = jax.vmap(lambda k: jax.vmap(lambda e: jax.random.fold_in(k, e))(jnp.arange(1, a.episodes + 1)))(keys)
    many = jax.jit(jax.vmap(jax.vmap(one, in_axes=(None, None, 0))))
    write_stats(jax.device_get(many(normalizer, actor_params, further)), a.tag,
                os.path.join(RESULTS, f"fig3_fig5_stats_{a.tag}.json"), env.config.frame_skip,
                env.config.episode_seconds)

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
  ax[2].set(ylabel="foot contact", xlabel="physical time (s)")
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
  ax[0].set(xlabel="torso height (m)", ylabel="δ (ms)")
  ax[1].set_xlabel("vertical velocity (m/s)")
  ax[0].legend(fontsize=7, markerscale=3)
  fig.suptitle(f"Fig. 5: Hopper (constrained), δ against the state it was chosen in [{tag}]", fontsize=10)
  fig.tight_layout()
  fig.savefig(os.path.join(RESULTS, f"fig5_{tag}.png"), dpi=110)
  plt.close(fig)


if __name__ == "__main__":
  main()
