"""``cli``: tyro over a dataclass, with each option's help its docstring as flowing text. The front
end of ``train.py`` and of the experiment scripts.

From an attribute docstring itself tyro 1.0 keeps every line break of an indented docstring (it
joins lines before removing their indent), so the help column comes out ragged at any terminal
width. ``help`` in a field's metadata is used as given, so this hands tyro the docstring there.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import functools
import inspect
import io
import os
import sys
import textwrap
import types
import typing

import tyro


@functools.cache  # once per class and process: a class's source does not change
def flowing_help(cls: type) -> type:
  """``cls`` with every field's docstring, and those of the dataclasses its fields hold, as the
  field's ``help``: paragraphs kept, lines joined, RST's double backticks single. Returns ``cls``."""
  try:
    body = ast.parse(textwrap.dedent(inspect.getsource(cls))).body[0].body
  except (OSError, TypeError):  # no source to read (a frozen install): tyro's own help stays
    return cls
  for node, doc in zip(body, body[1:]):
    if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
        and isinstance(doc, ast.Expr) and isinstance(doc.value, ast.Constant)
        and isinstance(doc.value.value, str) and node.target.id in cls.__dataclass_fields__):
      field = cls.__dataclass_fields__[node.target.id]
      paragraphs = inspect.cleandoc(doc.value.value).split("\n\n")
      text = "\n\n".join(" ".join(p.split()) for p in paragraphs).replace("``", "`")
      field.metadata = types.MappingProxyType({**field.metadata, "help": text})
  for hint in typing.get_type_hints(cls, include_extras=True).values():
    while typing.get_origin(hint) is typing.Annotated:
      hint = typing.get_args(hint)[0]
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
      flowing_help(hint)
  return cls


_BOX = "╭╮╰╯│─━┃"


def one_line(box: str) -> str:
  """The message of one of tyro's error boxes as one line: its text before the box's first rule,
  the wrapped lines joined (the title and the pointer to --help dropped)."""
  lines = box.strip().splitlines()
  if lines and lines[0].lstrip().startswith(("╭", "┏")):
    lines = lines[1:]  # the top border, with the title
  body: list[str] = []
  for raw in lines:
    text = raw.strip().strip("│┃").strip()
    if not text.strip(_BOX + " "):  # blank, or a rule: the message ends at the first rule
      if body and text:
        break
      continue
    body.append(text)
  return " ".join(body) or box.strip()


def cli(cls: type, **kwargs):
  """``tyro.cli(cls, **kwargs)`` with ``flowing_help``; a parsing error is one line on stderr,
  ``<prog>: error: <message>``, and exit code 2 (--help prints as tyro prints it)."""
  captured = io.StringIO()
  try:
    with contextlib.redirect_stderr(captured):
      return tyro.cli(flowing_help(cls), **kwargs)
  except SystemExit as e:
    if e.code not in (0, None):
      prog = kwargs.get("prog") or os.path.basename(sys.argv[0]) or "train.py"
      print(f"{prog}: error: {one_line(captured.getvalue())}", file=sys.stderr)
      raise SystemExit(2) from None
    raise
  finally:
    if not isinstance(sys.exc_info()[1], SystemExit) or sys.exc_info()[1].code in (0, None):
      sys.stderr.write(captured.getvalue())
