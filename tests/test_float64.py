"""The float64 modules (parity with Gymnasium to ~1e-9, contact frames to 1e-12) in their own
process with JAX_ENABLE_X64=1: jax's x64 flag cannot be mixed safely inside one process. The
process starts when the suite is collected (conftest.py), so it runs beside the other tests."""

import pytest

from conftest import X64, float64_result


@pytest.mark.skipif(X64, reason="already running in float64")
def test_parity_and_contact_frames_hold_in_float64():
  code, output = float64_result()
  assert code == 0, output[-9000:]
  assert "passed" in output and "failed" not in output and "skipped" not in output
