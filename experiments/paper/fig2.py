"""Fig. 2: episode return and decision steps per episode vs. total decision steps (mean and
min-max band over seeds), three modes x the envs that have curves.

    python experiments/paper/fig2.py --tag gpu   # reads results/curves_<env>_<tag>.csv
"""


import curves  # noqa: E402

if __name__ == "__main__":
  curves.cli("fig2", "env_steps", "total decision steps (all envs)",
             "Fig. 2: return and decisions per episode vs. total decisions")
