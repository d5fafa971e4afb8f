"""Typed wrappers around numba's decorators: compiled kernels that keep their Python signatures.

Kernels are cached on disk, so each compiles once per machine and type signature (the first
run of a fresh install pays about 15 s of compilation, measured on 2 cores). numba checks a
cached kernel against its own source file only, not against the kernels it calls; so the
cache lives in a folder named by a hash of all of dcbrl's sources, and any change of any source
starts a fresh cache. The folder is ``$DCBRL_CACHE_DIR``, else ``$XDG_CACHE_HOME/dcbrl`` or
``~/.cache/dcbrl``, else the temp dir.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba

Fn = TypeVar("Fn", bound=Callable[..., Any])


def _cache_dir() -> str:
    digest = hashlib.sha256()
    for path in sorted(Path(__file__).parent.rglob("*.py")):
        digest.update(path.read_bytes())
    home = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    base = os.environ.get("DCBRL_CACHE_DIR") or str(Path(home) / "dcbrl")
    for root in (base, str(Path(tempfile.gettempdir()) / "dcbrl-cache")):
        folder = Path(root) / "numba" / digest.hexdigest()[:16]
        try:
            folder.mkdir(parents=True, exist_ok=True)
            return str(folder)
        except OSError:
            continue
    return ""


if not os.environ.get("NUMBA_CACHE_DIR"):
    numba.config.CACHE_DIR = _cache_dir()  # type: ignore[attr-defined]


def jit(fn: Fn) -> Fn:
    """Compile `fn` in nopython mode (callable from Python and from other kernels)."""
    return cast(Fn, numba.njit(cache=True)(fn))


def jit_inline(fn: Fn) -> Fn:
    """`jit`, inlined into compiled callers: for the small per-step kernels of the hot loop,
    where a call's argument passing costs more than the work."""
    return cast(Fn, numba.njit(cache=True, inline="always")(fn))


def ufunc(*signatures: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Compile a scalar rule into a NumPy ufunc: it then takes scalars or arrays, in Python
    and in kernels alike, so one function states the rule for every caller."""

    def wrap(fn: Callable[..., Any]) -> Callable[..., Any]:
        compiled: Callable[..., Any] = numba.vectorize(  # type: ignore[no-untyped-call]
            list(signatures), cache=True)(fn)
        return compiled

    return wrap
