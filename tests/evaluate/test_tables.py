"""CSV and Markdown tables, including a study's empty ones (no predicted case)."""

import csv

from delaycomp.evaluate.tables import markdown_table, write_csv


def test_a_table_by_hand(tmp_path):
    rows = [{"case": "ideal", "Omega": 0.12345}, {"case": "delayed", "Omega": float("nan")}]
    assert markdown_table(rows, digits=2) == ("| case | Omega |\n|---|---|\n| ideal | 0.12 |\n"
                                              "| delayed | – |\n")
    path = write_csv(rows, tmp_path / "t.csv")
    with path.open(encoding="utf-8") as f:
        assert list(csv.DictReader(f)) == [{"case": "ideal", "Omega": "0.12345"},
                                           {"case": "delayed", "Omega": "nan"}]


def test_no_rows_give_an_empty_file_and_none_in_markdown(tmp_path):
    assert markdown_table([]) == "(none)\n"
    assert markdown_table([], ["case"]) == "| case |\n|---|\n"
    assert write_csv([], tmp_path / "t.csv").read_text(encoding="utf-8") == ""
