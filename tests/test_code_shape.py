"""The code keeps the shape the architecture map promises: short functions, one owner for the run
folder's file names, and no library logic hidden in the CLI."""

from __future__ import annotations

import ast
import re
from pathlib import Path

from conftest import ROOT

PACKAGE = ROOT / "rnbf_cli"
MAX_LINES = 60


def functions(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node


def body_lines(f) -> int:
    """A function's length after its signature and docstring: the formatter puts each parameter of
    a long signature on a line of its own (a CLI command's options), and those are declarations."""
    body = (
        f.body[1:]
        if len(f.body) > 1
        and isinstance(f.body[0], ast.Expr)
        and isinstance(getattr(f.body[0], "value", None), ast.Constant)
        and isinstance(f.body[0].value.value, str)
        else f.body
    )
    return f.end_lineno - body[0].lineno + 1


def test_no_function_body_is_longer_than_60_lines():
    long = [
        f"{p.relative_to(ROOT)}:{f.lineno} {f.name} ({body_lines(f)} lines)"
        for p in sorted(PACKAGE.rglob("*.py"))
        for f in functions(p)
        if body_lines(f) > MAX_LINES
    ]
    assert not long, long


def test_only_the_run_folder_module_names_its_files():
    names = re.compile(r'"(run\.json|model\.pt|snapshots|config\.yaml|floor\.json|log\.jsonl|probe\.jsonl)"')
    found = [
        f"{p.relative_to(ROOT)}:{n}"
        for p in sorted(PACKAGE.rglob("*.py"))
        if p.name != "runfolder.py"
        for n, line in enumerate(p.read_text().splitlines(), 1)
        if names.search(line)
    ]
    assert not found, found


def test_cli_commands_hold_no_library_logic():
    """A command parses flags, makes one library call and prints: no loops, no file writes."""
    for path in sorted((PACKAGE / "cli").glob("*.py")):
        for f in functions(path):
            loops = [n for n in ast.walk(f) if isinstance(n, (ast.For, ast.While))]
            printing = f.name.startswith("print_") or f.name in ("emit_json", "stop_on_signals", "handle_errors")
            assert not loops or printing, f"{path.name}:{f.lineno} {f.name} loops outside a print helper"
            calls = {n.func.attr for n in ast.walk(f) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)}
            assert not calls & {"write_text", "write_bytes", "mkdir", "unlink", "rmtree"}, f"{path.name}:{f.name}"


def test_only_the_encoding_module_chooses_between_the_encodings():
    """sdf/encoding.py maps `model.encoding` to a class; everywhere else asks the encoding what
    it can do (its fused form, its numpy form, its own parameters), never which one it is."""
    import re

    switch = re.compile(
        r"encoding\s*(==|!=|\bin\b|\bnot in\b)|isinstance\([^)]*(GridEncoding|PositionalEmbedding)"
        r"|[\"'](grid|pe)[\"']\s*(==|!=)|(==|!=)\s*[\"'](grid|pe)[\"']"
    )
    found = [
        f"{p.relative_to(ROOT)}:{i}: {line.strip()}"
        for p in sorted((ROOT / "rnbf_cli").rglob("*.py"))
        if p.name != "encoding.py" and p.parent.name not in ("readers", "fixtures")  # there: images' encodings
        for i, line in enumerate(p.read_text().splitlines(), 1)
        if switch.search(line)
    ]
    assert found == []
