"""The README: its result tables are what the result files say, and it speaks of the project only."""

import re
from pathlib import Path

from benchmarks import readme_tables

ROOT = Path(__file__).resolve().parents[1]


def test_tables_match_the_result_files():
    text = (ROOT / "README.md").read_text()
    assert readme_tables.BLOCK.search(text), "README.md has no generated table"
    assert readme_tables.render(text) == text, "stale: run python -m benchmarks.readme_tables"


def test_no_references_outside_the_repo():
    words = re.compile(r"NOTES-mjx|ARCHITECTURE\.md|STYLE\.md|\bsession\b|\bissue \d", re.I)
    files = [ROOT / "README.md", *ROOT.glob("saphari_jax/**/*.py"), *ROOT.glob("experiments/*.py"),
             *ROOT.glob("notebooks/*.ipynb"), *ROOT.glob("tests/*.py"), *ROOT.glob("benchmarks/*.py"),
             *ROOT.glob("benchmarks/results/**/*.json"), *ROOT.glob("benchmarks/results/**/*.md")]
    hits = [f"{f.relative_to(ROOT)}:{i + 1}" for f in files if f.name != "test_readme.py"
            for i, line in enumerate(f.read_text().splitlines()) if words.search(line)]
    assert not hits, hits


def test_readme_says_paper_and_random_seed():
    """'paper' for the document, 'random seed' for the RNG: never a bare 'the seed'."""
    text = (ROOT / "README.md").read_text()
    assert not re.search(r"\b[Tt]he seed\b|\bseed's\b", text)
