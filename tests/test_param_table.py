"""tools/param_table.py: the parameter table of docs/parameters.md is the one generated from
gateway.params.PARAMS, and the table documents every parameter (unit, range, default, relaxing direction, meaning)."""

from __future__ import annotations


import pytest

from support import REPO_ROOT

from altguard_tools import param_table  # noqa: E402

from gateway.config import load_config  # noqa: E402
from gateway.params import PARAMS, config_value, markdown_table  # noqa: E402


def test_docs_section_is_the_generated_table() -> None:
    doc = (REPO_ROOT / param_table.DOC).read_text(encoding="utf-8")
    assert doc.count(param_table.SECTION.start) == 1 and doc.count(param_table.SECTION.end) == 1
    assert param_table.SECTION.between_markers(doc) == param_table.table(), \
        f"{param_table.DOC} parameter table is stale: python tools/param_table.py --write {param_table.DOC}"
    assert param_table.main(["--check", str(REPO_ROOT / param_table.DOC)]) == 0


def test_every_parameter_is_a_row_with_its_range_default_and_direction() -> None:
    defaults = load_config()
    rows = markdown_table(defaults).splitlines()[2:]
    assert len(rows) == len(PARAMS)
    for row, spec in zip(rows, PARAMS):
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[0] == f"`{spec.name}`" and cells[1] == f"`{spec.key}`"
        assert cells[3] == spec.range_doc() and cells[4] == f"{spec.to_param(config_value(defaults, spec.key)):g}"
        assert cells[5].startswith(spec.relax_doc() + ": ") and cells[6] == spec.meaning
    assert "0.05 .. 0.95" in rows[[p.name for p in PARAMS].index("AG_HOVER_THR")]
    assert "`params.max_ceiling_m`" in rows[0]


def test_check_fails_on_a_stale_table_and_write_rewrites_only_between_the_markers(tmp_path, capsys) -> None:
    doc = tmp_path / "parameters.md"
    doc.write_text(f"before\n{param_table.SECTION.start}\n| old |\n{param_table.SECTION.end}\nafter\n", encoding="utf-8")
    assert param_table.main(["--check", str(doc)]) == 1
    assert "stale" in capsys.readouterr().err
    assert param_table.main(["--write", str(doc)]) == 0
    text = doc.read_text(encoding="utf-8")
    assert text.startswith("before\n") and text.endswith(f"{param_table.SECTION.end}\nafter\n")
    assert param_table.main(["--check", str(doc)]) == 0


@pytest.mark.parametrize("text", ["no markers here\n", f"{param_table.SECTION.end}\n{param_table.SECTION.start}\n"])
def test_missing_markers_raise(tmp_path, text: str) -> None:
    with pytest.raises(ValueError):
        param_table.SECTION.between_markers(text)
