"""dcbrl's kernel decorators, and calling a compiled kernel without numba's dispatch.

`jit`, `jit_nogil` and `jit_inline` compile in nopython mode with the pipeline in force
(``DCBRL_JIT``: "dcbrl", numba's plus `dcbrl._jit.passes`, or "stock", numba's own) and cache
the code in dcbrl's folder (`dcbrl._jit.cache`). `ensure_compiled` tells a caller, before it
waits, whether a kernel is about to be compiled (the first run's notice, `dcbrl warmup`).
"""

from __future__ import annotations

import functools
import inspect
import time
from collections.abc import Callable, Sequence
from typing import Any, TypeVar, cast

import numba
import numpy as np
from numba.core import sigutils
from numba.extending import overload

from dcbrl._jit.aside import Call, compiled_aside
from dcbrl._jit.cache import enable_cache, pipeline, release
from dcbrl._jit.passes import Compiler

Fn = TypeVar("Fn", bound=Callable[..., Any])

#: The compiler pipeline of this process ("dcbrl" or "stock"), from ``DCBRL_JIT``.
PIPELINE = pipeline()
_OPTIONS: dict[str, Any] = {} if PIPELINE == "stock" else {"pipeline_class": Compiler}


def _compile(fn: Fn, **options: Any) -> Fn:
    return cast(Fn, enable_cache(numba.njit(**_OPTIONS, **options)(fn)))


def jit(fn: Fn) -> Fn:
    """Compile `fn` in nopython mode (callable from Python and from other kernels)."""
    return _compile(fn)


def jit_nogil(fn: Fn) -> Fn:
    """`jit`, releasing the GIL while it runs: for whole-world kernels run on parallel threads."""
    return _compile(fn, nogil=True)


def jit_inline(fn: Fn) -> Fn:
    """`jit`, inlined into compiled callers: for the small per-step kernels of the hot loop,
    where a call's argument passing costs more than the work."""
    return _compile(fn, inline="always")


def ensure_compiled(kernel: Any, args: tuple[Any, ...],
                    before: Callable[[], None] | None = None,
                    aside: Callable[[], Sequence[Call]] = tuple) -> float:
    """Make `kernel`'s code for the types of `args` ready: loaded if the cache has it, else
    compiled, with before() called first (to say so) and the callees aside() lists compiled
    meanwhile in a second process (`dcbrl._jit.aside`). Returns the seconds compiling took (0:
    already there or loaded). Anything but a numba dispatcher is left alone."""
    if not hasattr(kernel, "overloads"):
        return 0.0
    sig = tuple(kernel.typeof_pyval(a) for a in args)
    if sig in kernel.overloads:
        return 0.0
    cached = kernel._cache.load_overload(sig, kernel.targetctx)  # (a miss claims the compile)
    if cached is not None:
        kernel.add_overload(cached)
        return 0.0
    try:
        if before is not None:
            before()
        start = time.perf_counter()
        with compiled_aside(aside()):
            kernel.compile(sig)
    finally:  # (given back when saved; else here, so no other process waits for it forever)
        claimed = getattr(kernel._cache, "claim_path", None)  # (no disk cache: no claim)
        release(claimed(sig) if claimed is not None else None)
    return time.perf_counter() - start


#: The array flags numba's type depends on (its layout, readonly and aligned): C_CONTIGUOUS,
#: F_CONTIGUOUS, ALIGNED, WRITEABLE (numpy's `flags.num` bits; OWNDATA, set for a base array
#: and not for its views, is not one of them).
_TYPED_FLAGS = 0x1 | 0x2 | 0x100 | 0x400


def type_key(value: Any) -> Any:
    """What numba's type of `value` depends on, computed in Python at a fraction of numba's
    typing: an array's class, dtype (and whether it is an aligned struct), dimensions,
    contiguity and flags; a tuple's class and its
    members' keys; an int's class and whether it fits int64; else the value's class. Values of
    equal keys have the same numba type, so `compiled_for`'s code may be called with them.
    (The dtype itself, not its `str`, which numpy builds anew at each read: half the time.)"""
    if isinstance(value, np.ndarray):  # (the class: a subclass, numba may type otherwise or not)
        dtype = value.dtype
        return type(value), dtype, dtype.isalignedstruct, value.ndim, value.flags.num & _TYPED_FLAGS
    if isinstance(value, tuple):
        return type(value), *[type_key(v) for v in value]
    if isinstance(value, int) and not isinstance(value, bool):
        return int, -(2**63) <= value < 2**63
    return type(value)


def compiled_for(kernel: Fn, *args: Any) -> Fn:
    """`kernel`'s compiled code for the types of `args`, to call without numba's dispatch; the
    dispatcher itself if it has none yet (its call then compiles or loads it).

    The dispatcher types every call's arguments, and a NamedTuple, which it has no fast
    fingerprint for, is typed in Python: about 1 ms for `run_world`'s, which `train` calls once
    per world. A caller whose calls all pass arguments of the same types (the same structures
    of arrays of the same dtypes and dimensions) types them once with this, and checks each
    further call's arguments by `type_key` (the compiled code does not check its arguments'
    types: an array of another dtype or layout would be read wrongly). Anything but a numba
    dispatcher (a test's or a benchmark's wrapper) is returned as it is.
    """
    dispatcher: Any = kernel
    if not hasattr(dispatcher, "overloads"):
        return kernel
    found = dispatcher.overloads.get(tuple(dispatcher.typeof_pyval(a) for a in args))
    return kernel if found is None else cast(Fn, found.entry_point)


def ufunc(signature: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Compile a scalar rule into a NumPy ufunc: it then takes scalars or arrays, in Python
    and in kernels alike, so one function states the rule for every caller.

    Nothing is compiled at import (loading one ufunc from numba's cache costs 0.1-0.2 s, ten of
    them were half of ``import dcbrl.experiments.runner``): a Python call builds the ufunc
    (`numba.vectorize`, cached on disk) on first use, and a kernel calls the scalar rule through
    `numba.extending.overload`, its arguments and result converted to `signature`'s types as the
    ufunc's single loop converts them, so both give the same values as before.
    """

    def wrap(fn: Callable[..., Any]) -> Callable[..., Any]:
        if numba.config.DISABLE_JIT:  # type: ignore[attr-defined]  # plain Python: the rule itself
            return fn
        built: list[Callable[..., Any]] = []

        @functools.wraps(fn)
        def call(*args: Any) -> Any:
            if not built:  # (not cached on disk: numba's ufunc cache has no dcbrl folder)
                built.append(numba.vectorize([signature])(fn))  # type: ignore[no-untyped-call]
            return built[0](*args)

        def typer(*args: Any) -> Callable[..., Any]:
            return impl

        impl = _converting(fn, signature)
        typer.__signature__ = inspect.signature(impl)  # type: ignore[attr-defined]
        overload(call)(typer)
        return call

    return wrap


#: How a kernel converts a scalar to a ufunc signature's type (the types dcbrl's rules use).
_CONVERT = {"float64": "float", "bool": "bool", "int64": "int"}


def _converting(fn: Callable[..., Any], signature: str) -> Callable[..., Any]:
    """A kernel-side implementation of `fn` with `fn`'s parameters, each converted to
    `signature`'s argument type and the result to its return type."""
    args, ret = sigutils.normalize_signature(signature)  # type: ignore[no-untyped-call]
    names = list(inspect.signature(fn).parameters)
    if len(names) != len(args):
        raise TypeError(f"{fn.__name__}: {len(names)} parameters, signature {signature!r}")
    body = ", ".join(f"{_CONVERT[str(t)]}({n})" for n, t in zip(names, args, strict=True))
    source = (f"def {fn.__name__}({', '.join(names)}):\n"
              f"    return {_CONVERT[str(ret)]}(_rule({body}))\n")
    namespace: dict[str, Any] = {"_rule": jit(fn)}
    # a fixed template over fn's own parameter names: no user input reaches it
    exec(source, namespace)
    return cast(Callable[..., Any], namespace[fn.__name__])
