"""The API notebook (experiments/api_example.ipynb) runs top to bottom."""

import ast
import json
import math
import os
import subprocess
import sys

import envs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NOTEBOOK = os.path.join(ROOT, "experiments", "api_example.ipynb")


def test_api_notebook_runs_top_to_bottom(tmp_path):
  cells = json.load(open(NOTEBOOK))["cells"]
  code = "\n\n".join("".join(c["source"]) for c in cells if c["cell_type"] == "code")
  script = tmp_path / "notebook.py"
  script.write_text("import jax\njax.config.update('jax_compilation_cache_dir', %r)\n"
                    "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0.5)\n%s\n"
                    % (os.environ.get("JAX_COMPILATION_CACHE_DIR", os.path.join(ROOT, ".jax_cache")), code))
  out = subprocess.run([sys.executable, str(script)], cwd=ROOT, capture_output=True, text=True, timeout=900)
  assert out.returncode == 0, out.stderr[-3000:]
  assert "time advanced (s):" in out.stdout and "eval_return" in out.stdout
  # Both chunks of both seeds on MJX hopper (constrained): finite losses, α and λ, every decision
  # time within the env's bounds, and the gradient steps of the iterations past learning_starts
  # (200 env steps at 8 envs: iterations 25..100 of 100, 2 updates each).
  chunks = [ast.literal_eval(line) for line in out.stdout.splitlines() if line.startswith("{'env_steps'")]
  assert [c["env_steps"] for c in chunks] == [[400.0, 400.0], [800.0, 800.0]]
  assert chunks[-1]["grad_steps"] == [152.0, 152.0]
  assert all(math.isfinite(x) for c in chunks for v in c.values() for x in v), chunks
  assert {"actor_loss", "alpha_loss", "dual_loss", "alpha"} <= set(chunks[-1])
  bounds = envs.make("hopper", mode="constrained").config
  assert all(bounds.decision_dt_min <= x <= bounds.decision_dt_max for c in chunks for x in c["decision_dt"])
  # The evaluation printed finite numbers for both seeds.
  assert "nan" not in out.stdout.split("eval_return")[1].split("}")[0]
