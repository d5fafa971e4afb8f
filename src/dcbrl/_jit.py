"""Typed wrappers around numba's decorators: compiled kernels that keep their Python signatures.

Every kernel is cached on disk (``cache=True``), so a kernel compiles once per machine and type
signature; the first run of a fresh install pays a few seconds of compilation.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba

Fn = TypeVar("Fn", bound=Callable[..., Any])


def jit(fn: Fn) -> Fn:
    """Compile `fn` in nopython mode (callable from Python and from other kernels)."""
    return cast(Fn, numba.njit(cache=True)(fn))


def ufunc(*signatures: str) -> Callable[[Fn], Fn]:
    """Compile a scalar rule into a NumPy ufunc: it then takes scalars or arrays, in Python
    and in kernels alike, so one function states the rule for every caller."""

    def wrap(fn: Fn) -> Fn:
        return cast(Fn, numba.vectorize(list(signatures), cache=True)(fn))

    return wrap
