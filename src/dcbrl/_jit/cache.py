"""Where the kernels' compiled code is cached on disk, and how a cache is read.

numba checks a cached kernel against its own source file only, not against the kernels it
calls; so the cache lives in a folder named by a hash of the sources the kernels are built
from (the kernel modules and what they import, `kernel_sources`, read from the import graph)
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
import re
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba
from numba.core.caching import (
    CompileResultCacheImpl,
    FunctionCache,
    _CacheLocator,
    _SourceFileBackedLocatorMixin,
)

#: The package's folder: the root of the paths that name its kernels in the cache.
PACKAGE = Path(__file__).resolve().parent.parent
#: What makes a module a kernel module: it imports numba, or one of dcbrl's kernel decorators.
_DECORATORS = frozenset({"jit", "jit_inline", "jit_nogil", "ufunc"})


#: A triple-quoted string (docstrings: an example's import there is no import).
_TRIPLE_QUOTED = re.compile(r"(\"\"\"|\'\'\').*?\1", re.S)
#: An import statement at a line's start: ``from M import names`` (names in parentheses may span
#: lines) or ``import M, N``.
_IMPORT = re.compile(r"^[ \t]*(?:from[ \t]+([\w.]+)[ \t]+import[ \t]*(\([^)]*\)|[^\n]*)"
                     r"|import[ \t]+([^\n]*))", re.M)


def _names(text: str) -> list[str]:
    """The names of an import list (``a, b as c`` or ``(a,\n b)``), comments dropped."""
    text = re.sub(r"#[^\n]*", "", text).strip().strip("()")
    return [part.split()[0] for part in text.split(",") if part.split()]


def _imports(source: str) -> tuple[bool, set[str]]:
    """Whether a module's source defines kernels (it imports numba or one of `_DECORATORS`), and
    the dcbrl modules (or module attributes) it imports anywhere, in a function too (an overload
    imports when numba types it). Read from the import statements' text, outside triple-quoted
    strings: parsing every module took 0.6 s of every process's start."""
    kernel, names = False, set()
    for match in _IMPORT.finditer(_TRIPLE_QUOTED.sub("", source)):
        module, listed, plain = match.groups()
        if plain is not None:
            modules = _names(plain)
            kernel = kernel or any(m.split(".")[0] == "numba" for m in modules)
            names.update(modules)
            continue
        imported = set(_names(listed))
        kernel = kernel or module.split(".")[0] == "numba" or (
            module.startswith("dcbrl._jit") and bool(imported & _DECORATORS))
        names.add(module)
        names.update(f"{module}.{name}" for name in imported)
    return kernel, {name for name in names if name.split(".")[0] == "dcbrl"}


def _module_file(name: str) -> Path | None:
    """The source of the dcbrl module `name` ("dcbrl.a.b"), or None if it names no module."""
    base = PACKAGE.joinpath(*name.split(".")[1:])
    for path in (base.with_suffix(".py"), base / "__init__.py"):
        if path.is_file():
            return path
    return None


@functools.cache
def kernel_sources() -> tuple[Path, ...]:
    """The package's sources the compiled kernels are built from: every kernel module (one that
    imports numba or a kernel decorator) and every dcbrl module it imports, to the closure, with
    their packages' ``__init__``. What is left (the command line, the store, the report, the
    PettingZoo driver, the studies) can change without recompiling a kernel; the import graph
    is read from the sources, so no list is kept by hand."""
    parsed = {path: _imports(path.read_text(encoding="utf-8"))
              for path in sorted(PACKAGE.rglob("*.py"))}
    todo = [path for path, (kernel, _) in parsed.items() if kernel]
    found: set[Path] = set()
    while todo:
        path = todo.pop()
        if path in found or path not in parsed:
            continue
        found.add(path)
        todo.extend(p for p in map(_module_file, parsed[path][1]) if p is not None)
        parent = path.parent if path.name != "__init__.py" else path.parent.parent
        if parent.is_relative_to(PACKAGE) and (parent / "__init__.py").is_file():
            todo.append(parent / "__init__.py")
    return tuple(sorted(found))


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
    # numba's bounds checks (NUMBA_BOUNDSCHECK=1, `make test-stock`) make other code: kept apart
    checked = numba.config.BOUNDSCHECK  # type: ignore[attr-defined]
    flavour = pipeline() + ("-boundscheck" if checked else "")
    digest = hashlib.sha256(flavour.encode())
    for path in kernel_sources():
        digest.update(path.relative_to(PACKAGE).as_posix().encode() + b"\0" + path.read_bytes())
    leaf = Path("numba") / f"{flavour}-{digest.hexdigest()[:16]}"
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
