"""Reading a study file is bounded (issue 24, item 6): a file over the stated size or not a
regular file is refused before it is read (a study path that was a symlink to /dev/zero read
until memory was gone), and a UTF-8 byte-order mark is accepted (it was "Invalid statement
(line 1, column 1)")."""

from __future__ import annotations

import os

import pytest
from study_helpers import TINY

from workflows.study.errors import StudyErrors
from workflows.study.loader import STUDY_FILE_MAX, load_study


def refusal(path) -> str:
    with pytest.raises(StudyErrors) as info:
        load_study(path)
    assert len(info.value.errors) == 1
    return str(info.value.errors[0])


def test_a_symlink_to_a_device_is_refused_unread(tmp_path):
    link = tmp_path / "s.toml"
    link.symlink_to("/dev/zero")
    assert refusal(link) == (f"{link}: (file) = (missing) — allowed: a regular file of at most "
                             "1 MiB (this one is a character device)")


def test_a_fifo_is_refused_without_blocking(tmp_path):
    fifo = tmp_path / "s.toml"
    os.mkfifo(fifo)
    assert refusal(fifo).endswith("allowed: a regular file of at most 1 MiB (this one is a "
                                  "named pipe)")


def test_a_study_file_over_the_limit_is_refused(tmp_path):
    big = tmp_path / "s.toml"
    big.write_text(TINY.read_text() + "#" * STUDY_FILE_MAX)
    assert refusal(big) == (f"{big}: (file) = (missing) — allowed: a regular file of at most "
                            f"1 MiB (this one: {big.stat().st_size} bytes)")


def test_a_byte_order_mark_is_accepted(tmp_path):
    p = tmp_path / "s.toml"
    p.write_bytes(b"\xef\xbb\xbf" + TINY.read_bytes())
    s = load_study(p)
    assert s.name == "tiny" and not s.text.startswith("\ufeff")
    assert [c.case_id for c in s.cases] == [c.case_id for c in load_study(TINY).cases]
