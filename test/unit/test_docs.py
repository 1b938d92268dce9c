"""The documentation says what the code does: its parameter tables are the code's tables, every
table is documented, and no page points outside the repository."""
import re
from pathlib import Path

import pytest

from coord_nn_control.tools.docs import TABLES, blocks, render

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("path", PAGES, ids=lambda p: p.name)
def test_parameter_tables_are_current(path):
    text = path.read_text()
    assert set(blocks(text)) <= set(TABLES)
    assert render(text) == text, "run: python -m coord_nn_control.tools.docs"


def test_every_table_is_documented():
    assert set().union(*(blocks(p.read_text()) for p in PAGES)) == set(TABLES)


@pytest.mark.parametrize("path", PAGES, ids=lambda p: p.name)
def test_links_stay_inside_the_repository(path):
    text = path.read_text()
    assert "../shared" not in text
    for target in re.findall(r"\]\(([^)#]+)\)", text):
        if "://" in target:
            continue
        assert (path.parent / target).resolve().is_relative_to(ROOT), target
        assert (path.parent / target).exists(), target
