"""Stage 1, the study: a TOML study file → a validated ``Study`` of typed cases.

``schema`` (the keys, read off the engine's dataclasses), ``loader`` (``load_study``: TOML,
``--set`` overrides, validation), ``grid`` (axes → cases), ``case`` (``CaseSpec``: the engine
objects of one case, what a worker receives), ``identity`` (case and stage ids, code version),
``errors`` (``StudyError``: file, key, value, allowed), ``names`` (the archive's own names,
what a zip group may be called).
"""
