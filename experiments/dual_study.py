"""How fast each dual update restores the decision-time budget, on the probe env (CPU, minutes).

Three phases, one train state carried through them; the probe rewards short δ, so without λ the
policy takes decisions below any budget:
  A. violated from a frozen start: λ = 1e-10, the policy's time action set 20 % below Δ = 0.1 s;
  B. slack: Δ lowered to 0.07 s (the policy now sits far above it, λ should fall to 0);
  C. violated again: Δ raised to 0.125 s (the policy is ~20 % below it).
Per phase it reports the gradient steps until the pooled on-policy decision time first reaches
0.97·Δ, its mean from then on, the steps until it stays ≥ 0.97·Δ for the rest of the phase, and
λ's range. The probe uses the linear time map here so that changing Δ does
not move the map (the log map is centred on Δ).

    python experiments/dual_study.py --out experiments/results/dual_study.json
"""

from __future__ import annotations

import dataclasses
import os
import pathlib
import time

import jax
import numpy as np
import tyro

from ctc_jax import TrainConfig, make_train  # noqa: E402
from ctc_jax.run.logger import write_json  # noqa: E402
from envs.probe import TrackingProbe  # noqa: E402

PHASES = (("A_violated_from_frozen", 0.1), ("B_slack", 0.07), ("C_violated_again", 0.125))

VARIANTS = {
    "projected K_i=3e-3": dict(dual_lr=3e-3, dual_kp=0.0),
    "projected K_i=1e-2": dict(dual_lr=1e-2, dual_kp=0.0),
    "projected K_i=3e-2": dict(dual_lr=3e-2, dual_kp=0.0),
    "pid K_i=1e-2 K_p=0.5 K_d=0.5": dict(dual_lr=1e-2, dual_kp=0.5, dual_kd=0.5),
    "projected K_i=1e-3": dict(dual_lr=1e-3, dual_kp=0.0),
    "pid K_i=1e-3 K_p=1": dict(dual_lr=1e-3, dual_kp=1.0),
    "pid K_i=1e-3 K_p=3": dict(dual_lr=1e-3, dual_kp=3.0),
    "pid K_i=3e-3 K_p=3": dict(dual_lr=3e-3, dual_kp=3.0),
    "pid K_i=3e-3 K_p=10": dict(dual_lr=3e-3, dual_kp=10.0),
    "pid K_i=3e-3 K_p=10, recent states": dict(dual_lr=3e-3, dual_kp=10.0,
                                               dual_estimator="recent"),
    "pid K_i=3e-3 K_p=10, margin 0.05": dict(dual_lr=3e-3, dual_kp=10.0,
                                             dual_margin=0.05),
    "pid K_i=3e-3 K_p=10, margin 0.08 (default)": dict(dual_lr=3e-3, dual_kp=10.0,
                                                       dual_margin=0.08),
}

BASE = TrainConfig(num_envs=16, total_env_steps=16 * 25, iterations_per_chunk=25, batch_size=128,
                   updates_per_step=1, buffer_size=50_000, learning_starts=320, actor_hidden=(64, 64),
                   critic_hidden=(64, 64), target_entropy=0.0, actor_lr=1e-3, critic_lr=1e-3,
                   alpha_lr=1e-3, init_lambda=1e-10, eval_envs=8, dual_margin=0.0,
                   train_budget_guard="off")  # the dual alone: no guard lengthens the decisions collected


@dataclasses.dataclass(frozen=True)
class Args:
  out: str = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results", "dual_study.json")
  """Where the JSON goes."""
  chunks_per_phase: int = 60
  """Chunks of 25 iterations (25 gradient steps) per phase."""
  variants: tuple[str, ...] = tuple(VARIANTS)
  """Which dual updates to run (names of VARIANTS)."""
  updates_per_step: int = 1
  """Gradient steps per iteration (the CPU runs use 8: more steps per window, more lag)."""
  seed: int = 0


def bias_time_action(state, env, decision_dt: float):
  """Sets the actor's time-action mean to the u of ``decision_dt`` at every state."""
  u = float(env.config.action_from_sim_dt(decision_dt / env.config.frame_skip))
  params = jax.tree.map(lambda x: x, state.learner.actor_params)
  last = sorted(params["params"]["MLP_0"])[-1]
  layer = params["params"]["MLP_0"][last]
  index = env.action_size - 1
  layer["kernel"] = layer["kernel"].at[:, index].set(0.0)
  layer["bias"] = layer["bias"].at[index].set(np.arctanh(u))
  return state.replace(learner=state.learner.replace(actor_params=params))


def steps_to_reach(pooled, grad_steps, target, start_steps):
  """Gradient steps after ``start_steps`` until the pooled decision time, once below 0.97·target
  (phase A opens on warm-up decisions at the target), is back at it, and its mean from then on
  (None, None if it never is)."""
  pooled = np.asarray(pooled)
  low = np.flatnonzero(pooled < 0.97 * target)
  ok = np.flatnonzero(pooled >= 0.97 * target)
  ok = ok[ok > low[0]] if len(low) else ok
  if not len(ok):
    return None, None
  return int(grad_steps[ok[0]] - start_steps), float(np.mean(pooled[ok[0]:]))


def steps_to_hold(pooled, grad_steps, target, start_steps):
  """Gradient steps after ``start_steps`` until the pooled decision time stays ≥ 0.97·target."""
  ok = np.asarray(pooled) >= 0.97 * target
  for i in range(len(ok)):
    if ok[i:].all():
      return int(grad_steps[i] - start_steps)
  return None


def run_variant(overrides: dict, args: Args) -> dict:
  config = dataclasses.replace(BASE, updates_per_step=args.updates_per_step, **overrides)
  state, result = None, {}
  for phase, target in PHASES:
    env = TrackingProbe("constrained", target_decision_dt=target, time_map="linear")
    init, train_chunk, _ = make_train(config, env)
    chunk = jax.jit(train_chunk)
    if state is None:
      state = bias_time_action(jax.jit(init)(jax.random.PRNGKey(args.seed)), env, 0.8 * target)
    start = int(state.grad_steps)
    rows = []
    for _ in range(args.chunks_per_phase):
      state, m = chunk(state)
      m = jax.device_get(m)
      rows.append({k: float(m[k]) for k in ("grad_steps", "pooled_decision_dt", "decision_dt", "lam",
                                             "reward")})
    pooled = [r["pooled_decision_dt"] for r in rows]
    lam = [r["lam"] for r in rows]
    steps = [r["grad_steps"] for r in rows]
    reach, mean_after = steps_to_reach(pooled, steps, target, start)
    result[phase] = {
        "target_decision_dt": target,
        "grad_steps_to_reach_0.97": reach, "pooled_mean_after_reach": mean_after,
        "grad_steps_to_hold_0.97": steps_to_hold(pooled, steps, target, start),
        "pooled_decision_dt_last5": float(np.mean(pooled[-5:])),
        "pooled_min_after_half": float(np.min(pooled[len(pooled) // 2:])),
        "pooled_std_after_half": float(np.std(pooled[len(pooled) // 2:])),
        "lam_min": float(np.min(lam)), "lam_max": float(np.max(lam)), "lam_last": lam[-1],
        "reward_last5": float(np.mean([r["reward"] for r in rows[-5:]])), "rows": rows}
    print(f"  {phase}: Δ={target} reach 0.97Δ after {reach} steps (mean then {mean_after}), hold "
          f"after {result[phase]['grad_steps_to_hold_0.97']} steps, 2nd-half min "
          f"{result[phase]['pooled_min_after_half']:.4f} std {result[phase]['pooled_std_after_half']:.4f}, "
          f"last5 {result[phase]['pooled_decision_dt_last5']:.4f}, λ {result[phase]['lam_min']:.3g}"
          f"..{result[phase]['lam_max']:.3g} (last {lam[-1]:.3g})", flush=True)
  return result


def main(args: Args) -> None:
  device = jax.devices()[0]
  out = {"device": f"{device.platform}:{device.device_kind}", "base": dataclasses.asdict(BASE),
         "chunks_per_phase": args.chunks_per_phase, "updates_per_step": args.updates_per_step,
         "variants": {}}
  for name in args.variants:
    start = time.perf_counter()
    print(name, flush=True)
    out["variants"][name] = {"overrides": VARIANTS[name], **run_variant(VARIANTS[name], args)}
    out["variants"][name]["wall_seconds"] = time.perf_counter() - start
    write_json(pathlib.Path(args.out), out)
  print(f"wrote {args.out}")


if __name__ == "__main__":
  main(tyro.cli(Args))
