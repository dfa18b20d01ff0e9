"""The float64 modules (parity with Gymnasium to ~1e-9, contact frames to 1e-12) in their own
process with JAX_ENABLE_X64=1: jax's x64 flag cannot be mixed safely inside one process."""

import os
import subprocess
import sys

import pytest

from conftest import X64

HERE = os.path.dirname(os.path.abspath(__file__))


@pytest.mark.skipif(X64, reason="already running in float64")
def test_parity_and_contact_frames_hold_in_float64():
  env = {**os.environ, "JAX_ENABLE_X64": "1"}
  proc = subprocess.run([sys.executable, "-m", "pytest", "test_parity.py", "test_mjx_contact.py", "-q",
                         "-p", "no:cacheprovider"], env=env, capture_output=True, text=True, cwd=HERE)
  assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-3000:]
  assert "passed" in proc.stdout and "failed" not in proc.stdout and "skipped" not in proc.stdout
