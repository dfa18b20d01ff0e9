"""Fig. 4: Fig. 2 with the total physical duration simulated (s) on the x-axis.

    python experiments/paper/fig4.py --tag gpu   # reads results/curves_<env>_<tag>.csv
"""


import curves  # noqa: E402

if __name__ == "__main__":
  curves.cli("fig4", "sim_seconds", "total physical duration simulated (s, all envs)",
             "Fig. 4: return and decisions per episode vs. physical duration")
