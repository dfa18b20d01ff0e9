"""The host's wall-clock pacing of compiled calls (ctc_jax/run/pacing.py)."""

import time

import pytest

from ctc_jax.run.pacing import Pacer, call_boundary, process_seconds


def test_pacer_sizes_calls_to_the_target_with_bounded_growth():
  pacer = Pacer(target_seconds=2.0, max_units=1000, first=4)
  assert pacer.size(1000) == 4
  pacer.observe(4, 0.04)  # 10 ms per unit: 200 wanted, growth caps at 4 x 4
  assert pacer.size(1000) == 16
  pacer.observe(16, 0.16)
  assert pacer.size(1000) == 64
  pacer.observe(64, 0.64)
  assert pacer.size(1000) == 200 and pacer.size(30) == 30  # never past the next boundary
  pacer.observe(200, 8.0)  # 40 ms per unit now: shrinks at once
  assert pacer.size(1000) == 50
  pacer.observe(50, 500.0)
  assert pacer.size(1000) == 1
  pacer.restart()
  assert pacer.size(1000) == 4


def test_pacer_off_runs_the_whole_chunk_and_rejects_bad_settings():
  pacer = Pacer(target_seconds=0.0, max_units=250)
  pacer.observe(250, 100.0)
  assert pacer.size(250) == 250 and pacer.size(100) == 100
  with pytest.raises(ValueError, match="target_seconds"):
    Pacer(-1.0, 10)
  with pytest.raises(ValueError, match="max_units"):
    Pacer(1.0, 0)


def test_process_seconds_counts_from_the_process_start():
  first = process_seconds()
  time.sleep(0.05)
  second = process_seconds()
  assert first > 0.0 and 0.0 < second - first < 5.0  # pytest's own start-up came before the first


def test_a_training_call_stops_at_the_chunk_end_an_evaluation_or_the_first_update():
  # chunks of 100 iterations, 250 in all, an evaluation every 40, the first update at iteration 30
  stops = [call_boundary(i, 100, 250, 40, 30) for i in (0, 30, 79, 80, 199, 240)]
  assert stops == [30, 40, 80, 100, 200, 250]
  assert call_boundary(0, 100, 250, 0, 0) == 100  # no evaluations, updates from the start
