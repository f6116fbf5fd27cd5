"""`repose validate --schema`: one aligned table of every key (pandas sizes the columns)."""

from __future__ import annotations

from workflows.cli.main import main
from workflows.study.schema import describe_schema


def test_schema_listing_is_one_aligned_table(capsys):
    assert main(["validate", "--schema", "tilt"]) == 0
    lines = capsys.readouterr().out.splitlines()
    head = lines[0]
    assert head.split() == ["key", "type", "default", "description"]
    rows = describe_schema("tilt")
    assert len(lines) == 1 + len(rows)
    starts = [head.index(c) for c in ("type", "default", "description")]
    for line, (key, kind, default, doc) in zip(lines[1:], rows, strict=True):
        # every column starts where its header does, even after the longest type
        assert line.startswith(key + " ")
        assert line[starts[2]:] == doc
        assert line[starts[1]:starts[2]].strip() == default
        assert line[starts[0]:starts[1]].strip() == kind
