"""What a user of ``python train.py ...`` waits for: compile, the first progress, each chunk, each
evaluation, and the exit after Ctrl-C. Runs train.py as a subprocess, timestamps its output,
sends SIGINT after ``--interrupt-after`` seconds of training, and writes one JSON.

    python experiments/responsiveness.py --out /tmp/resp.json -- --env ant --num-envs 256

Every figure is wall-clock on the machine it ran on (named in the JSON); a benchmark, not a test.
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import platform
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time

import tyro

ROOT = pathlib.Path(__file__).resolve().parent.parent


def _reader(stream, lines: list, t0: float) -> None:
  """Timestamps every piece of output, split at newlines and at tqdm's carriage returns."""
  fd, pending = stream.fileno(), ""
  while True:
    data = os.read(fd, 4096)
    if not data:
      break
    pending += data.decode(errors="replace")
    *pieces, pending = re.split(r"[\r\n]", pending)
    for piece in pieces:
      if piece.strip():
        lines.append((time.monotonic() - t0, piece))
        print(f"[{lines[-1][0]:7.1f}s] {piece}", flush=True)


_PROGRESS = re.compile(r"([\d.]+)([kMG]?)/[\d.]+[kMG]?\s*\[")


def _first_progress(lines, after: float):
  """Time of tqdm's first update showing a nonzero step count after ``after``."""
  for t, line in lines:
    match = _PROGRESS.search(line)
    if t > after and match and float(match.group(1)) > 0:
      return t
  return None


@dataclasses.dataclass(frozen=True)
class Args:
  """Options of this script; train.py's come after ``--``."""
  out: str
  """JSON written here."""
  interrupt_after: float = 60.0
  """Seconds after 'compiled in' to send SIGINT (0: let the run finish)."""
  timeout: float = 540.0
  """Kill the run after this many seconds."""


def main(argv=None) -> int:
  argv = sys.argv[1:] if argv is None else list(argv)
  split = argv.index("--") if "--" in argv else len(argv)
  args, train_args = tyro.cli(Args, args=argv[:split], description=__doc__), argv[split + 1:]
  log_dir = tempfile.mkdtemp(prefix="resp-")
  cmd = [sys.executable, str(ROOT / "train.py"), *train_args, "--log-dir", log_dir,
         "--run-name", "run"]
  t0 = time.monotonic()
  proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          env={**os.environ, "PYTHONUNBUFFERED": "1"})
  out_lines, err_lines = [], []  # (seconds since start, text); tqdm writes to stderr
  threads = [threading.Thread(target=_reader, args=(s, lines, t0), daemon=True)
             for s, lines in ((proc.stdout, out_lines), (proc.stderr, err_lines))]
  for t in threads:
    t.start()
  result = {"cmd": train_args, "host": f"{platform.machine()}, {os.cpu_count()} CPUs"}
  def compiled_at():
    return next((t for t, line in list(out_lines) if line.startswith("compiled in")), None)

  interrupted_at = None
  while proc.poll() is None and time.monotonic() - t0 < args.timeout:
    c = compiled_at()
    if args.interrupt_after and c is not None and interrupted_at is None \
        and time.monotonic() - t0 > c + args.interrupt_after:
      proc.send_signal(signal.SIGINT)
      interrupted_at = time.monotonic() - t0
    time.sleep(0.1)
  if proc.poll() is None:
    proc.kill()
  exited_at = time.monotonic() - t0
  for t in threads:
    t.join(timeout=5)
  metrics = pathlib.Path(log_dir) / "run" / "metrics.jsonl"
  records = [json.loads(line) for line in metrics.read_text().splitlines()] if metrics.exists() else []
  wall0 = time.time() - exited_at  # metrics.jsonl stamps time.time(); map it onto t0
  train = [r for r in records if r["kind"] == "train"]
  evals = [r for r in records if r["kind"] == "eval"]
  c = compiled_at()
  config = pathlib.Path(log_dir) / "run" / "config.json"
  if config.exists():
    derived = json.loads(config.read_text())["derived"]
    result["device"] = f"{derived['backend']}:{derived.get('device_kind')}"
  result.update({
      "returncode": proc.returncode, "compiled_at_s": c,
      "first_record_at_s": (records[0]["time"] - wall0) if records else None,
      "first_progress_at_s": _first_progress(err_lines, c) if c is not None else None,
      "first_train_record_at_s": (train[0]["time"] - wall0) if train else None,
      "interrupt_sent_at_s": interrupted_at, "exited_at_s": exited_at,
      "exit_after_interrupt_s": (exited_at - interrupted_at) if interrupted_at else None,
      "train": [{k: r.get(k) for k in ("env_steps", "chunk_seconds", "chunk_calls", "steps_per_second")}
                for r in train],
      "eval": [{k: r.get(k) for k in ("env_steps", "eval_wall_seconds", "eval_decisions", "eval_return")}
               for r in evals],
      "events": [r for r in records if r["kind"] == "event"],
      "stdout_tail": [line for _, line in out_lines[-20:]],
      "stderr_tail": [line for _, line in err_lines[-20:]],
  })
  pathlib.Path(args.out).write_text(json.dumps(result, indent=1))
  print(json.dumps({k: result.get(k) for k in ("device", "returncode", "compiled_at_s", "first_progress_at_s", "first_train_record_at_s",
                                           "exit_after_interrupt_s")}), flush=True)
  return 0


if __name__ == "__main__":
  sys.exit(main())
