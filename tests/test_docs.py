"""The documents against the tree: their sizes, every results file they name exists, and every
committed results file is named by a document or loaded by a test."""

from __future__ import annotations

import pathlib
import re
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
RESULTS = ROOT / "experiments" / "results"
DOCS = [ROOT / "README.md", ROOT / "experiments" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
# a results path as the documents write it: results/<name> (or experiments/results/<name>), no
# placeholders (learning_<card>.json names a family, not a file), none of another repository
# (owner/name@commit:results/...)
NAMED = re.compile(r"(?<![:\w])results/([^\s`'\")\],;|]+)")
DATED = re.compile(r"\b(20\d\d-\d\d-\d\d|since 20\d\d|as of 20\d\d)\b")


def committed_results() -> list[str]:
  try:
    out = subprocess.run(["git", "ls-files", "experiments/results"], cwd=ROOT, capture_output=True,
                         text=True, check=True).stdout
  except (OSError, subprocess.CalledProcessError):
    pytest.skip("not a git checkout")
  return [str(pathlib.Path(p).relative_to("experiments/results")) for p in out.split()]


def text_of(paths) -> str:
  return "\n".join(p.read_text() for p in paths)


def test_the_readme_is_a_screenful_per_question_and_each_doc_is_short():
  assert len((ROOT / "README.md").read_text().splitlines()) <= 200
  for doc in DOCS[1:]:
    assert len(doc.read_text().splitlines()) <= 400, doc.name
  assert {p.name for p in DOCS[2:]} >= {"design.md", "physics.md", "benchmarks.md", "paper.md"}


def test_the_documents_have_no_dated_entries():
  for doc in DOCS:
    assert not DATED.findall(doc.read_text()), doc.name


def test_every_results_file_a_document_names_exists():
  missing = sorted({f"{doc.name}: {name}" for doc in DOCS for name in NAMED.findall(doc.read_text())
                    if not any(c in name for c in "<*{") and not (RESULTS / name.rstrip(".:")).exists()})
  assert not missing


def test_every_committed_results_file_is_named_by_a_document_or_loaded_by_a_test():
  named = text_of(DOCS) + text_of(sorted((ROOT / "tests").rglob("*.py")))
  unnamed = [name for name in committed_results()
             if name not in named and pathlib.PurePath(name).name not in named
             and not any(parent.as_posix() + "/" in named for parent in pathlib.PurePath(name).parents
                         if parent.as_posix() != ".")]
  assert not unnamed, f"{len(unnamed)} committed results files nothing names, e.g. {unnamed[:5]}"


def test_the_results_folder_is_small():
  size = sum((RESULTS / name).stat().st_size for name in committed_results())
  assert size <= 10 * 2**20, f"{size / 2**20:.1f} MiB"
