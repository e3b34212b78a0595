"""The one JSONL reader: records in order, a half-written last line skipped, any other bad line refused."""

from __future__ import annotations

import pytest

from asciivla.core.jsonl import read_jsonl


def test_records_in_order_blank_lines_skipped(tmp_path):
    p = tmp_path / "a.jsonl"
    p.write_text('{"a": 1}\n\n{"a": 2}\n')
    assert read_jsonl(p) == [{"a": 1}, {"a": 2}]


def test_a_half_written_last_line_is_not_a_record(tmp_path):
    p = tmp_path / "a.jsonl"
    p.write_text('{"a": 1}\n{"a": 2}\n{"a": 3, "b"')
    assert read_jsonl(p) == [{"a": 1}, {"a": 2}]
    p.write_text('{"a": 1}\n{"a": 2, "b\n\n')  # the bad line is the last non-blank one
    assert read_jsonl(p) == [{"a": 1}]


def test_a_bad_line_before_the_last_names_file_and_line(tmp_path):
    p = tmp_path / "a.jsonl"
    p.write_text('{"a": 1}\n{"a": \n{"a": 3}\n')
    with pytest.raises(ValueError, match=r"a\.jsonl:2: not a JSON line"):
        read_jsonl(p)


def test_a_missing_file(tmp_path):
    assert read_jsonl(tmp_path / "none.jsonl") == []
    with pytest.raises(FileNotFoundError):
        read_jsonl(tmp_path / "none.jsonl", missing_ok=False)
