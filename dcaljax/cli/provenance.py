"""What a results file records so that its numbers can be reproduced: the versions of Python,
NumPy, JAX and dcaljax, the git commit of the code (when it runs from a git checkout), the
devices, and the program's full configuration."""
from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess

import jax
import numpy as np

import dcaljax

_ROOT = os.path.dirname(os.path.dirname(os.path.abspath(dcaljax.__file__)))  # the checkout holding the package


def _dcaljax_version():
    v = getattr(dcaljax, "__version__", None)
    if v:
        return v
    try:
        return importlib.metadata.version("dcaljax")
    except importlib.metadata.PackageNotFoundError:
        return None


def _git(*args):
    try:
        p = subprocess.run(["git", "-C", _ROOT, *args], capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return p.stdout.strip() if p.returncode == 0 else None


def provenance(config=None) -> dict:
    """{python, numpy, jax, jaxlib, dcaljax: versions; commit (None outside a git checkout),
    dirty (uncommitted changes to tracked files); devices: platform, count, kinds, processes;
    x64; config: `config` as given (a JSON-able dict)}. Call it after the devices are set up."""
    commit = _git("rev-parse", "HEAD")
    dirty = None if commit is None else bool(_git("status", "--porcelain", "--untracked-files=no"))
    devs = jax.devices()
    try:
        jaxlib = importlib.metadata.version("jaxlib")
    except importlib.metadata.PackageNotFoundError:
        jaxlib = None
    return {"python": platform.python_version(), "numpy": np.__version__, "jax": jax.__version__, "jaxlib": jaxlib,
            "dcaljax": _dcaljax_version(), "commit": commit, "dirty": dirty,
            "devices": {"platform": devs[0].platform, "count": len(devs),
                        "kinds": sorted({d.device_kind for d in devs}), "processes": jax.process_count()},
            "x64": bool(jax.config.jax_enable_x64), "config": config}
