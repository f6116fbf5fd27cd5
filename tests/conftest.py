"""Shared test configuration.

Its presence puts tests/ on sys.path (pytest's rootdir conftest), so test modules import the
slow references as ``import naive``. Engine scenes live in tests/engine/scenes.py.
"""
