"""The code's shape (issue 58's rules): no module over 300 lines, and nothing under experiments/
that edits sys.path or imports a private name of the package or the envs."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
MODULES = sorted(p for d in ("ctc_jax", "envs", "experiments") for p in (ROOT / d).rglob("*.py"))


def test_no_module_is_over_300_lines():
  long = {str(p.relative_to(ROOT)): n for p in MODULES if (n := len(p.read_text().splitlines())) > 300}
  assert MODULES and not long, long


def test_experiments_neither_edit_sys_path_nor_import_private_names():
  private = re.compile(r"^\s*from (ctc_jax|envs)[\w.]* import .*\b_[a-z]\w*", re.M)
  for path in (p for p in MODULES if p.parts[len(ROOT.parts)] == "experiments"):
    text = path.read_text()
    assert "sys.path" not in text, path
    assert not private.search(text), (path, private.search(text).group(0))
