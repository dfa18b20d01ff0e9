"""The side runs (conftest.SIDE_RUNS): modules run by their own pytest process, started when the
suite is collected, so they run beside the other tests. Each test here waits for one of them."""

import pytest

from conftest import X64, side_run_result


def _passed(name: str) -> None:
  code, output = side_run_result(name)
  assert code == 0, output[-9000:]
  summary = output.strip().splitlines()[-1]
  assert "passed" in summary, output[-9000:]
  for bad in ("failed", "error", "skipped"):
    assert bad not in summary, output[-9000:]


@pytest.mark.skipif(X64, reason="already running in float64")
def test_parity_and_contact_frames_hold_in_float64():
  """Parity with Gymnasium to ~1e-9 and contact frames to 1e-12, with JAX_ENABLE_X64=1."""
  _passed("float64")


@pytest.mark.skipif(X64, reason="the float32 side run is a float32 process")
def test_line_search_and_notebook_pass_in_their_own_process():
  """test_mjx_linesearch.py and test_notebook.py, which share no compiled program with the rest."""
  _passed("float32")
