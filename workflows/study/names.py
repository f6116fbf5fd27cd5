"""The names a study gives its archive, and the ones the archive holds of its own.

Contract: the archive (``archive.dataset.build_dataset``) writes ``STATUS_VARIABLES`` for every
case, archives a protocol's ``time`` result as ``SAMPLE_TIME`` when it is not the shared time
coordinate, and renames a result whose name a grid coordinate already has to
``RESULT_PREFIX + name``; its ``HEADLINE_ATTR`` attribute names its headline variables.
``group_name_problem`` says why a zip group cannot have a name: one
netCDF or the query options refuse, or one of ``names_in_use`` (a variable, a result dimension
or a parameter of the archive), so that the study refuses it before any work (issue 24: zip
groups "a/b", "$x^$", ``status``, ``history`` ran every case and then wrote no archive;
``[grid.zip.seed]`` of two box sizes read as a seed scatter). A leaf: the archive imports it
without the engine.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Mapping

STATUS_VARIABLES: tuple[str, ...] = ("status", "status_reason", "case_id", "stage_id")
SAMPLE_TIME = "sample_time"
# the archive attribute listing its headline variables, most telling first: its protocol's
# ``Protocol.headline`` at the run, so that readers need not import the registry (the engine)
HEADLINE_ATTR = "headline_variables"
RESULT_PREFIX = "result_"
# a zip group names a netCDF dimension and a --where/--mean-over axis: netCDF (4.10) refuses
# '/', control characters, trailing spaces, a first character other than a letter, digit or '_'
# ("$x^$", "-x") and more than 255 bytes; '=' and ',' would split a --where item
GROUP_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_-]{0,254}")
GROUP_NAME_TEXT = ("a name of letters, digits, '_' and '-', not starting with '-', at most 255 "
                   "characters (it names a netCDF dimension and a --where axis)")


def names_in_use(result_names: Iterable[str], result_dims: Iterable[str]) -> dict[str, str]:
    """The variable and dimension names an archive holds besides its grid's, with what each is.

    Args:
        result_names: the protocol's result variables (``Protocol.result_names``).
        result_dims: the dimensions of its array results (``Protocol.result_dims``).
    """
    out = dict.fromkeys(STATUS_VARIABLES, "a variable of every archive")
    out.update(dict.fromkeys(result_dims, "a dimension of the results"))
    for name in (*result_names, SAMPLE_TIME):
        out.setdefault(name, "a result variable")
        out.setdefault(RESULT_PREFIX + name, "a result variable")
    return out


def group_name_problem(group: str, in_use: Mapping[str, str]) -> str | None:
    """Why a zip group cannot be called ``group`` (None: it can).

    Args:
        group: the name, as ``[grid.zip.NAME]`` gives it.
        in_use: name → what it is, of every name the archive holds besides the groups'
            (``names_in_use`` and the parameters').
    """
    if not GROUP_NAME.fullmatch(group):
        return GROUP_NAME_TEXT
    if group in in_use:
        return f"a name the archive does not use already ({group!r} is {in_use[group]})"
    return None
