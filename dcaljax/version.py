"""`version()`: the installed package's version, else the one in the checkout's pyproject.toml
(`dcaljax.__version__`, computed on first use: reading package metadata takes a while);
`versions()`: it and those of the libraries a result depends on."""

from __future__ import annotations

import functools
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


@functools.lru_cache(maxsize=None)
def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as installed

    try:
        return installed("dcaljax")
    except PackageNotFoundError:
        return _from_pyproject()


def versions() -> dict:
    """{dcaljax, jax, jaxlib, numpy, python}: the versions a log or a results file records."""
    import platform

    import jax
    import jaxlib
    import numpy as np

    return {
        "dcaljax": version(),
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }
