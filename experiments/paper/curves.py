"""Reading the CSV curves of ``train_modes.py`` and drawing them (shared by fig2.py and fig4.py)."""

from __future__ import annotations

import csv
import dataclasses
import glob
import json
import os
import sys

import numpy as np
import tyro

RESULTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "results")
MODE_STYLE = {"mdp": ("tab:gray", "MDP (fixed δ)"), "ctc": ("tab:orange", "CTC (λ = 0)"),
              "constrained": ("tab:blue", "constrained CTC")}


def load(path: str) -> dict[str, dict[str, np.ndarray]]:
  """{mode: {column: array (seeds, chunks)}} from one curves CSV."""
  rows = list(csv.DictReader(open(path)))
  out = {}
  for mode in dict.fromkeys(r["mode"] for r in rows):
    mine = [r for r in rows if r["mode"] == mode]
    seeds = sorted({int(r["seed"]) for r in mine})
    chunks = sorted({int(r["chunk"]) for r in mine})
    table = {}
    for col in mine[0]:
      if col == "mode":
        continue
      grid = np.full((len(seeds), len(chunks)), np.nan)
      for r in mine:
        value = r[col]
        grid[seeds.index(int(r["seed"])), chunks.index(int(r["chunk"]))] = float(value) if value else np.nan
      table[col] = grid
    out[mode] = table
  return out


def find(env: str, tag: str) -> str:
  path = os.path.join(RESULTS, f"curves_{env}_{tag}.csv")
  if not os.path.exists(path):
    raise FileNotFoundError(f"{path} is missing; run experiments/paper/train_modes.py --env {env} --tag {tag}")
  return path


def tags_available() -> list[str]:
  return sorted({os.path.basename(p)[len("curves_"):-4].split("_", 1)[1]
                 for p in glob.glob(os.path.join(RESULTS, "curves_*.csv"))})


def run_record(env: str, tag: str, results: str) -> dict:
  """``<results>/run_<env>_<tag>.json`` as written by train_modes.py ({} if absent)."""
  path = os.path.join(results, f"run_{env}_{tag}.json")
  if not os.path.exists(path):
    return {}
  with open(path) as f:
    return json.load(f)


def output_name(tags: tuple[str, ...], name: str | None, script: str) -> str:
  """What the files a script writes from ``tags`` are named by: the one tag, or ``name`` (needed
  for several, refused before anything is read when absent)."""
  if not tags:
    raise SystemExit(f"{script}: error: --tag needs at least one tag")
  if len(tags) > 1 and not name:
    raise SystemExit(f"{script}: error: several tags ({' '.join(tags)}) need --name for the files written")
  return name or tags[0]


def load_modes(env: str, tags: tuple[str, ...], results: str | None = None,
               pool: bool = False) -> tuple[dict, dict]:
  """One env's modes from the curves of several tags (modes trained in different calls or on
  different cards), each mode from the first tag in ``tags`` that has it: (``load``'s
  {mode: columns}, a run record whose ``modes`` give each mode's own record plus its ``tag`` and
  ``device``). One tag gives that tag's curves and record as they are; ({}, {}) where none has curves.
  ``pool``: a mode in several tags (the same settings on other seeds) has the seeds of all of them,
  in the order of ``tags`` (chunks a run lacks are NaN); its record is the first tag's, with every
  tag in ``tag``, every card in ``device`` and every run's loop and compile seconds in
  ``train_seconds_by_tag`` and ``compile_seconds_by_tag``."""
  results = RESULTS if results is None else results
  data, run = {}, {}
  for tag in tags:
    path = os.path.join(results, f"curves_{env}_{tag}.csv")
    if not os.path.exists(path):
      continue
    record = run_record(env, tag, results)
    if len(tags) == 1:
      return load(path), record
    run.setdefault("args", record.get("args")); run.setdefault("train_config", record.get("train_config"))
    for mode, cols in load(path).items():
      own = (record.get("modes") or {}).get(mode, {})
      device = own.get("device", record.get("device"))
      if mode not in data:
        data[mode] = cols
        run.setdefault("modes", {})[mode] = {**own, "tag": tag, "device": device}
      elif pool:
        data[mode] = {c: _stack_seeds(data[mode][c], cols[c]) for c in data[mode]}
        mine = run["modes"][mode]
        for key in ("train_seconds", "compile_seconds"):  # each run's own, beside the first's
          mine.setdefault(f"{key}_by_tag", [mine.get(key)]).append(own.get(key))
        mine["tag"] += f" + {tag}"
        if device not in mine["device"].split(" + "):
          mine["device"] += f" + {device}"
  return data, run


def _stack_seeds(a: np.ndarray, b: np.ndarray) -> np.ndarray:
  """(seeds, chunks) arrays one above the other, the shorter padded with NaN chunks."""
  width = max(a.shape[1], b.shape[1])
  pad = lambda x: np.pad(x, ((0, 0), (0, width - x.shape[1])), constant_values=np.nan)  # noqa: E731
  return np.concatenate([pad(a), pad(b)], axis=0)


def card(device: str | None) -> str:
  """A device string short enough for a table cell or a title: ``gpu:NVIDIA H100 80GB HBM3`` -> ``H100``,
  ``cpu:cpu`` -> ``CPU``; several joined by " + " (seeds pooled from runs on several machines) each."""
  if device and " + " in device:
    return " + ".join(dict.fromkeys(card(part) for part in device.split(" + ")))
  short = (device or "?").removeprefix("gpu:").removeprefix("NVIDIA ").split(" ")[0]
  return "CPU" if short == "cpu:cpu" else short


def _run_scale(info: dict) -> str:
  """``N seeds x M envs, G=.., physics ..`` from a run record; on a GPU also the physics' matmul
  precision: float32 where the record says ``highest`` or carries a ``recipe`` (today's code, which
  always runs float32), else TF32 (the committed GPU runs of before 2026-12-21)."""
  a = info.get("args") or info.get("settings") or {}
  g = (info.get("train_config") or {}).get("updates_per_step", a.get("updates_per_step"))
  products = ""  # on NVIDIA GPUs JAX's default precision rounds the physics' products to TF32
  if str(info.get("device", "")).startswith("gpu"):
    float32 = a.get("matmul_precision") == "highest" or "recipe" in a
    products = " (float32 products)" if float32 else " (TF32 products)"
  return (f"{a.get('seeds', '?')} seeds x {a.get('num_envs', '?')} envs, G={g}, "
          f"physics {a.get('physics', '?')}{products}")


def scale_modes(env: str, run: dict) -> str:
  """``scale``'s line for modes from several tags (``load_modes``' record): each mode's device and tag."""
  groups = {}  # (device, tag): modes, so that modes from one run record share one entry
  for mode, r in (run.get("modes") or {}).items():
    groups.setdefault((card(r.get("device")), r["tag"]), []).append(mode)
  where = "; ".join(f"{', '.join(modes)} {device} [{tag}]" for (device, tag), modes in groups.items())
  return f"{env}: {where}; {_run_scale(run)}"


def scale(env: str, tag: str) -> str:
  """One line naming the machine and scale of a run, from ``run_<env>_<tag>.json`` ('' if absent)."""
  info = run_record(env, tag, RESULTS)
  if not info:
    return ""
  host = f" (host {info['host']})" if "host" in info else ""
  return f"{env}: {info.get('device', '?')}{host}, {_run_scale(info)}"


def band(ax, x, y, mode):
  """Mean over seeds with a min-max band; NaN chunks (no finished episode) are skipped."""
  color, label = MODE_STYLE.get(mode, (None, mode))
  x = np.nanmean(x, 0)
  keep = ~np.all(np.isnan(y), 0)
  if not keep.any():
    return
  with np.errstate(all="ignore"):
    mean, lo, hi = np.nanmean(y[:, keep], 0), np.nanmin(y[:, keep], 0), np.nanmax(y[:, keep], 0)
  ax.plot(x[keep], mean, color=color, label=label)
  ax.fill_between(x[keep], lo, hi, color=color, alpha=0.2, linewidth=0)


def evaluated_densely(cols: dict) -> bool:
  """Whether Figs. 2 and 4 draw a mode's evaluations as its curve: at least 3 of them, and one
  every 6 chunks or more often. Otherwise (e.g. evaluations only every 15 chunks, or at the end)
  the curve is the training episodes and the evaluations are points over it."""
  count = int(np.min(np.sum(np.isfinite(cols["eval_return"]), axis=1)))  # the fewest over seeds
  return count >= max(3, cols["eval_return"].shape[1] / 6)


def points(ax, x, y, mode):
  """Mean over seeds at the chunks every seed evaluated, with min-max bars."""
  color, _ = MODE_STYLE.get(mode, (None, mode))
  keep = np.all(np.isfinite(y), 0)
  if keep.any():
    mean = np.mean(y[:, keep], 0)
    ax.errorbar(np.nanmean(x, 0)[keep], mean, yerr=[mean - np.min(y[:, keep], 0), np.max(y[:, keep], 0) - mean],
                fmt="o", color=color, capsize=3, markersize=5)


def figure(envs_: list[str], tags: tuple[str, ...] | str, x_col: str, x_label: str, title: str, path: str,
           name: str | None = None) -> str:
  """Two rows (episode return, decisions per episode) by one column per env; each mode from the
  first of ``tags`` that has it (``load_modes``)."""
  tags = (tags,) if isinstance(tags, str) else tuple(tags)
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt

  fig, axes = plt.subplots(2, len(envs_), figsize=(max(4.2 * len(envs_), 7.0), 6.5 + 0.2 * len(envs_)), squeeze=False)
  scales = []
  for j, env in enumerate(envs_):
    if len(tags) == 1:
      find(env, tags[0])
    data, run = load_modes(env, tags)
    scales.append(scale(env, tags[0]) if len(tags) == 1 else scale_modes(env, run))
    source = "eval" if all(evaluated_densely(cols) for cols in data.values()) else "episode"
    for mode, cols in data.items():
      band(axes[0, j], cols[x_col], cols[f"{source}_return"], mode)
      band(axes[1, j], cols[x_col], cols[f"{source}_decisions"], mode)
      if source == "episode":  # the few evaluations there are, as points over the training curve
        points(axes[0, j], cols[x_col], cols["eval_return"], mode)
        points(axes[1, j], cols[x_col], cols["eval_decisions"], mode)
    axes[0, j].set_title(env)
    what = "deterministic eval" if source == "eval" else "training episodes; points: eval"
    axes[0, j].set_ylabel(f"episode return ({what})")
    axes[1, j].set_ylabel(f"decision steps per episode ({'eval' if source == 'eval' else 'training'})")
    axes[1, j].set_xlabel(x_label)
    for ax in axes[:, j]:
      ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
  axes[0, 0].legend(fontsize=8)
  lines = [f"{title} [{name or tags[0]}]"] + [line for line in scales if line]
  fig.suptitle("\n".join(lines), fontsize=9)
  fig.tight_layout()
  fig.savefig(path, dpi=110)
  plt.close(fig)
  return path


@dataclasses.dataclass(frozen=True)
class FigureArgs:
  tag: tuple[str, ...] = ("gpu",)
  """Which runs: results/curves_<env>_<tag>.csv; with several tags each mode comes from the
  first tag that has it."""
  envs: tuple[str, ...] = ("hopper", "walker2d", "ant")
  name: str | None = None
  """The figure's file is <fig>_<name>.png (default: the tag; needed with several tags)."""


def cli(name: str, x_col: str, x_label: str, title: str, argv=None) -> str:
  """The command line of fig2.py / fig4.py: draws ``results/<name>_<tag>.png``."""
  a = tyro.cli(FigureArgs, args=argv, description=title)
  out = output_name(a.tag, a.name, f"{name}.py")
  have = [e for e in a.envs if any(os.path.exists(os.path.join(RESULTS, f"curves_{e}_{t}.csv")) for t in a.tag)]
  if not have:
    sys.exit(f"no curves for tag {' '.join(a.tag)!r}; tags with curves: {tags_available()}")
  path = figure(have, a.tag, x_col, x_label, title, os.path.join(RESULTS, f"{name}_{out}.png"), out)
  print(path)
  return path
