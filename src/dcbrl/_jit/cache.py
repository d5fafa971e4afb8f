"""Where the kernels' compiled code is cached on disk, and how a cache is read.

numba checks a cached kernel against its own source file only, not against the kernels it
calls; so the cache lives in a folder named by a hash of the sources the kernels are built
from (every source but the command line's and the experiment plumbing's, `NOT_IN_KERNELS`)
and by the compiler pipeline (`DCBRL_JIT`), and any change of one of them starts a fresh
cache. Inside it a kernel is found by its module's path in the package (`KernelLocator`), so
another checkout of the same sources reuses the cache. The folder is ``$DCBRL_CACHE_DIR``, else
``$XDG_CACHE_HOME/dcbrl`` or ``~/.cache/dcbrl``, else the temp dir.

A warm cache on a read-only file system (a container image, a cluster's shared folder) is
read as it is; what is compiled anew there is kept in memory only. Only dcbrl's dispatchers use
this cache (`KernelCache`): numba's global settings stay as they were for other code.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

from numba.core.caching import (
    CompileResultCacheImpl,
    FunctionCache,
    _CacheLocator,
    _SourceFileBackedLocatorMixin,
)

#: The package's folder: the root of the paths that name its kernels in the cache.
PACKAGE = Path(__file__).resolve().parent.parent
#: Modules no kernel module imports (`tests/test_jit.py` checks it): the command line and the
#: experiment plumbing (store, report, figures, backends). Left out of the cache's key, so that
#: editing them does not recompile the kernels; every other source is in the key. A name
#: ending in "/" is a folder: every module in it.
NOT_IN_KERNELS = (
    "cli.py", "results.py", "experiments/aggregate.py", "experiments/backends.py",
    "experiments/background.py", "experiments/compare.py", "experiments/export.py",
    "experiments/html.py", "experiments/interrupts.py", "experiments/jobs.py",
    "experiments/lock.py", "experiments/plots.py", "experiments/report.py",
    "experiments/report_helper.py", "experiments/runner.py", "experiments/stats.py",
    "experiments/store.py", "experiments/studies/", "experiments/warmup.py",
)


def _in_key(name: str) -> bool:
    """Whether the package source `name` (a path inside the package) is in the cache's key."""
    return not any(name == left or (left.endswith("/") and name.startswith(left))
                   for left in NOT_IN_KERNELS)


def pipeline() -> str:
    """The compiler pipeline in force: "dcbrl" (numba's plus dcbrl's passes, the default) or
    "stock" (numba's own, ``DCBRL_JIT=stock``), read once per process."""
    value = os.environ.get("DCBRL_JIT", "dcbrl").strip().lower() or "dcbrl"
    if value not in ("dcbrl", "stock"):
        raise ValueError(f"DCBRL_JIT={value!r}: expected 'dcbrl' or 'stock'")
    return value


def cache_root() -> Path:
    """The folder that holds the kernel caches of every source version."""
    home = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(os.environ.get("DCBRL_CACHE_DIR") or str(Path(home) / "dcbrl"))


@functools.cache
def cache_dir() -> str:
    """The folder of the kernels' cache: the sources' hash and the pipeline under the root (or
    under the temp dir when the root can be neither made nor read); "" if neither works."""
    digest = hashlib.sha256(pipeline().encode())
    for path in sorted(PACKAGE.rglob("*.py")):
        name = path.relative_to(PACKAGE).as_posix()
        if _in_key(name):
            digest.update(name.encode() + b"\0" + path.read_bytes())
    leaf = Path("numba") / f"{pipeline()}-{digest.hexdigest()[:16]}"
    for root in (cache_root(), Path(tempfile.gettempdir()) / "dcbrl-cache"):
        folder = root / leaf
        if folder.is_dir() and os.access(folder, os.R_OK | os.X_OK):
            return str(folder)  # there already: read-only or not
        try:
            folder.mkdir(parents=True, exist_ok=True)
            return str(folder)
        except OSError:
            continue
    return ""


def writable(folder: str) -> bool:
    """Whether compiled kernels can be saved into `folder`."""
    return bool(folder) and os.access(folder, os.W_OK | os.X_OK)


class KernelLocator(_SourceFileBackedLocatorMixin, _CacheLocator):
    """A dcbrl kernel's place in the cache: `cache_dir` plus its module's folder in the
    package (not a hash of its absolute path, numba's default), so another checkout or install
    of the same sources finds it. A folder that exists but cannot be written is used to load
    from (`KernelCache` then saves nothing)."""

    def __init__(self, py_func: Callable[..., Any], py_file: str) -> None:
        self._py_file = py_file
        self._lineno = py_func.__code__.co_firstlineno
        inside = Path(py_file).resolve().parent.relative_to(PACKAGE).parts
        self._cache_path = os.path.join(cache_dir(), "-".join(("dcbrl", *inside)))

    def get_cache_path(self) -> str:
        return self._cache_path

    def ensure_cache_path(self) -> None:
        try:
            super().ensure_cache_path()  # type: ignore[no-untyped-call]
        except OSError:
            if not os.access(self._cache_path, os.R_OK | os.X_OK):
                raise  # neither writable nor there to read

    @classmethod
    def from_function(cls, py_func: Callable[..., Any], py_file: str) -> Any:
        if not cache_dir() or not Path(py_file).resolve().is_relative_to(PACKAGE):
            return None
        return super().from_function(py_func, py_file)  # type: ignore[no-untyped-call]


class _KernelCacheImpl(CompileResultCacheImpl):
    """numba's cache of compile results, located by `KernelLocator` only."""

    _locator_classes = [KernelLocator]


class KernelCache(FunctionCache):
    """numba's per-function cache in dcbrl's folder; on a read-only cache a kernel compiled
    anew is not saved (it stays in memory) instead of failing the run."""

    _impl_class = _KernelCacheImpl

    def save_overload(self, sig: Any, data: Any) -> None:
        with contextlib.suppress(OSError):  # a read-only cache: used as it is
            super().save_overload(sig, data)  # type: ignore[no-untyped-call]


def enable_cache(dispatcher: Any) -> Any:
    """Give a numba dispatcher dcbrl's cache (what ``cache=True`` does with numba's own, without
    changing numba's settings for other code); without a usable folder, no disk cache."""
    if not hasattr(dispatcher, "py_func"):  # NUMBA_DISABLE_JIT: a plain function
        return dispatcher
    # numba raises RuntimeError when no locator applies (no folder to read or write): the
    # kernel then compiles in every process
    with contextlib.suppress(RuntimeError):
        dispatcher._cache = KernelCache(dispatcher.py_func)  # type: ignore[no-untyped-call]
    return dispatcher
