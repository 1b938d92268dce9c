"""The README and docs/ document what the code does: their parameter tables are the code's
tables, and every table is in one of them."""
from pathlib import Path

import pytest

from msg_config.docs import TABLES, blocks, render

ROOT = Path(__file__).resolve().parents[1]
FILES = [ROOT / "README.md", ROOT / "docs" / "ros_interface.md"]


@pytest.mark.parametrize("path", FILES, ids=lambda p: p.name)
def test_parameter_tables_are_current(path):
    text = path.read_text()
    assert set(blocks(text)) <= set(TABLES)
    assert render(text) == text, f"run: python -m msg_config.docs {path.relative_to(ROOT)}"


def test_every_table_is_documented():
    assert set().union(*(blocks(p.read_text()) for p in FILES)) == set(TABLES)
