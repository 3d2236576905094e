"""`__version__`: the installed package's version, else the one in the checkout's pyproject.toml."""
from __future__ import annotations

import os
import re


def _from_pyproject() -> str:
    path = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "pyproject.toml")
    try:
        with open(path) as f:
            m = re.search(r'^version\s*=\s*"([^"]+)"', f.read(), re.M)
    except OSError:
        m = None
    return m.group(1) if m else "unknown"


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("dcaljax")
    except PackageNotFoundError:
        return _from_pyproject()


__version__ = _version()
