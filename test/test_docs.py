"""The documentation says what the code does: the parameter tables of docs/parameters.md are
the code's tables, and no page points outside the repository."""
import re
from pathlib import Path

from msg_config.docs import TABLES, blocks, render

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_parameter_tables_are_current():
    text = (ROOT / "docs" / "parameters.md").read_text()
    assert sorted(blocks(text)) == sorted(TABLES)
    assert render(text) == text, "run: python -m msg_config.docs docs/parameters.md"


def test_links_stay_inside_the_repository():
    for page in PAGES:
        text = page.read_text()
        assert "../shared" not in text, page
        for target in re.findall(r"\]\(([^)#]+)\)", text):
            if "://" in target:
                continue
            assert (page.parent / target).resolve().is_relative_to(ROOT), (page, target)
            assert (page.parent / target).exists(), (page, target)
