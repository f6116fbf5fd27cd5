"""Shared test configuration.

Its presence puts tests/ on sys.path (pytest's rootdir conftest), so test modules import the
slow references as ``import naive``; engine scenes live in tests/engine/scenes.py.

With tests/ on sys.path the folders tests/engine and tests/workflows (no __init__.py) are
namespace-package candidates named like the real packages. A regular package found anywhere on
sys.path wins over them, so the repository root is put on sys.path too: plain ``pytest`` then
imports the project's engine and workflows as ``python -m pytest`` (cwd on the path) does,
instead of failing on an empty namespace package.
"""

import sys
from pathlib import Path

_ROOT = str(Path(__file__).resolve().parent.parent)
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)
