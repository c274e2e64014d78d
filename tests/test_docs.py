"""The documents say what is, and where it comes from: the README is a manual of bounded size,
BENCHMARKS.md is the results page its generator writes, with each section's provenance, every
decision the code cites exists, and no project file tells the story of its own making."""

from __future__ import annotations

import re
import sys

from conftest import ROOT

DECISIONS = ROOT / "docs" / "decisions.md"
CITED = re.compile(r"\bD([1-9][0-9]?)\b")  # D7, D13; not D435, not 3D
TEXT = [
    ROOT / "README.md",
    ROOT / "BENCHMARKS.md",
    ROOT / "Makefile",
    ROOT / "pyproject.toml",
    *sorted((ROOT / "docs").glob("*.md")),
    *sorted((ROOT / "benchmarks").rglob("*.md")),
    *sorted(
        p
        for d in ("rnbf_cli", "benchmarks", "scripts", "tests", "fixtures", ".ci")
        for p in (ROOT / d).rglob("*")
        if p.suffix in (".py", ".sh", ".md", ".yaml", "") and p.is_file() and "__pycache__" not in p.parts
    ),
]

# Words of a lab notebook: which session or issue did what, rounds of work, what it was before.
HISTORY = re.compile(
    r"\b(?:first|second|third|fourth|fifth|sixth|seventh|eighth|ninth|tenth|eleventh|twelfth|\w+teenth|"
    r"\w+tieth|twenty-\w+|thirty-\w+) session\b|\b(?:this|that|a later|an earlier|the last|the next|previous) "
    r"(?:work )?session\b|\bissue \d+\b|\bround \d+\b|\bbefore (?:the|this) fix\b|\buntil this (?:run|change)\b|"
    r"\bwe tried\b|\bhistory of (?:attempts|experiments)\b|\bthe (?:old|earlier) default\b",
    re.IGNORECASE,
)


def test_the_readme_is_a_manual_of_bounded_size():
    text = (ROOT / "README.md").read_text()
    lines = text.splitlines()
    assert len(lines) <= 350, len(lines)
    assert lines.index("## Set-up: two commands") < lines.index("## Contents") + 20  # the set-up first
    for heading in (
        "## Contents",
        "## Your own recording: from a bag to a checked barrier",
        "## Presets",
        "## Use from Python",
        "## Dataset formats",
    ):
        assert heading in lines, heading
    commands = {
        "ingest",
        "info",
        "train",
        "dump-config",
        "export-mesh",
        "export-slice",
        "render",
        "eval",
        "sweep",
        "compare-losses",
        "cbf-check",
        "simulate",
        "view",
    }
    for name in commands:  # every command with an example
        assert re.search(rf"^rnbf {name}\b", text, re.M) or f"rnbf {name} " in text, name


def test_benchmarks_is_the_generated_results_page_with_each_sections_provenance():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from results_page import SECTIONS, render
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    page = (ROOT / "BENCHMARKS.md").read_text()
    assert page == render(), "BENCHMARKS.md differs from what benchmarks/results_page.py writes: run `make results`"
    assert len(page.splitlines()) <= 400
    sections = page.split("\n## ")[1:]
    assert len(sections) == len([s for s in SECTIONS if s[2].exists()]) >= 6
    for s in sections:
        line = next(x for x in s.splitlines() if x.startswith("Command `"))
        assert re.search(r"commit `[0-9a-f]{7}", line) and re.search(r"\d{4}-\d\d-\d\d \d\d:\d\d UTC", line), line
        assert re.search(r"(AMD|Intel|ARM|Apple)\b", line), line  # the CPU


def test_every_decision_the_project_cites_exists():
    entries = set(re.findall(r"^## D(\d+) · ", DECISIONS.read_text(), re.M))
    assert len(entries) >= 15
    cited = {(p.relative_to(ROOT), n) for p in TEXT if p != DECISIONS for n in CITED.findall(p.read_text(errors="ignore"))}
    assert {n for _, n in cited} >= {"1", "7", "11"}  # the code and the README cite them
    assert [c for c in sorted(cited) if c[1] not in entries] == []


def test_no_project_file_tells_the_story_of_its_making():
    found = [
        f"{p.relative_to(ROOT)}:{i}: {line.strip()[:100]}"
        for p in TEXT
        if p.name != "test_docs.py"
        for i, line in enumerate(p.read_text(errors="ignore").splitlines(), 1)
        if HISTORY.search(line)
    ]
    assert found == []


def test_the_history_check_catches_a_notebook_line(tmp_path):
    for line in (
        "Until the thirty-first session the snapshot was early.",
        "Fixed in issue 14.",
        "The earlier default was 0.2.",
        "Rerun in the twenty-third session",
    ):
        assert HISTORY.search(line), line
    assert not HISTORY.search("the trials replicate the paper's Table I; D435 noise; a pytest session fixture")
