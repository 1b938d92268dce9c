"""The README documents what the code does: its parameter tables are the code's tables."""
from pathlib import Path

from msg_config.docs import TABLES, blocks, render

README = Path(__file__).resolve().parents[1] / "README.md"


def test_readme_parameter_tables_are_current():
    text = README.read_text()
    assert sorted(blocks(text)) == sorted(TABLES)
    assert render(text) == text, "run: python -m msg_config.docs README.md"
