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

In a writable cache a kernel's compile is claimed first (`claim`: a lock file per kernel and
signature, held until its code is saved), so processes that share the cache compile each kernel
once: a process that misses a kernel another one is compiling waits for that one's claim and
loads the code it saved (`dcbrl._jit.aside` compiles a caller's callees in a second process so).
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import os
import re
import tempfile
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numba
from numba.core import event, sigutils
from numba.core.caching import (
    CompileResultCacheImpl,
    FunctionCache,
    _CacheLocator,
    _SourceFileBackedLocatorMixin,
)

try:
    import fcntl
except ImportError:  # (Windows: no claims; every process compiles what it misses)
    fcntl = None  # type: ignore[assignment]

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


@functools.cache
def claims_dir() -> str | None:
    """The folder of the claim files (in the cache), None if the cache is not writable."""
    if fcntl is None or not writable(cache_dir()):
        return None
    folder = os.path.join(cache_dir(), "claims")
    try:
        os.makedirs(folder, exist_ok=True)
    except OSError:
        return None
    return folder


#: The claims this process holds: lock file -> its open file (flock'ed), and the lock of the map.
_HELD: dict[str, Any] = {}
_HELD_LOCK = threading.Lock()


def claim(path: str, wait: bool) -> bool:
    """Take the claim `path` (an exclusive lock on that file): at once or not at all, or with
    `wait`, once its holder (another process) has released it. True if this process holds it
    now (also when it held it already: claims are re-entrant); False if not taken, or the file
    system has no locks (compiling then goes on unclaimed, as without claims)."""
    if fcntl is None:
        return False
    with _HELD_LOCK:
        if path in _HELD:
            return True
    try:
        handle = open(path, "a+b")  # noqa: SIM115  (held open while claimed)
    except OSError:
        return False
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
    except OSError:
        handle.close()
        return False
    with _HELD_LOCK:
        _HELD[path] = handle
    return True


@contextlib.contextmanager
def _locked(path: str | None) -> Iterator[None]:
    """Hold an exclusive lock on the file `path` for the block (none: no path or no locks)."""
    if fcntl is None or path is None:
        yield
        return
    with open(path, "a+b") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield


def release(path: str | None) -> None:
    """Give the claim `path` back (nothing if this process does not hold it)."""
    with _HELD_LOCK:
        handle = _HELD.pop(path, None) if path is not None else None
    if handle is not None:
        handle.close()  # (closing the file drops its lock)


class KernelCache(FunctionCache):
    """numba's per-function cache in dcbrl's folder; on a read-only cache a kernel compiled
    anew is not saved (it stays in memory) instead of failing the run. In a writable one a
    missing kernel is claimed before numba compiles it (`claim`), and the claim given back once
    its code is saved (or its compile failed: `_ReleaseOnError`)."""

    _impl_class = _KernelCacheImpl

    def __init__(self, py_func: Callable[..., Any]) -> None:
        super().__init__(py_func)  # type: ignore[no-untyped-call]
        #: the kernel, as its claims name it
        self.kernel = (f"{py_func.__module__}.{py_func.__qualname__}:"
                       f"{py_func.__code__.co_firstlineno}")

    def claim_path(self, sig: Any) -> str | None:
        """The claim file of this kernel's compile for `sig` (None: no writable cache)."""
        folder = claims_dir()
        if folder is None:
            return None
        args = sigutils.normalize_signature(sig)[0]  # type: ignore[no-untyped-call]
        name = hashlib.sha256(f"{self.kernel}\0{args}".encode()).hexdigest()[:24]
        return os.path.join(folder, f"{name}.claim")

    def load_overload(self, sig: Any, target_context: Any) -> Any:
        """The cached code for `sig`; if there is none and another process is compiling it,
        the code that process saves (waited for); else None, with the compile claimed."""
        found = super().load_overload(sig, target_context)  # type: ignore[no-untyped-call]
        path = None if found is not None else self.claim_path(sig)
        if path is None:
            return found
        with _HELD_LOCK:
            ours = path in _HELD
        if not claim(path, wait=True) or ours:
            return None
        _ReleaseOnError.register()
        found = super().load_overload(sig, target_context)  # type: ignore[no-untyped-call]
        if found is not None:  # saved by the process whose claim was waited for
            release(path)
        return found

    def save_overload(self, sig: Any, data: Any) -> None:
        """Save `sig`'s code (nothing on a read-only cache), then give its claim back. The
        kernel's index (one per function, every signature's entry) is read, extended and written
        under a lock of its own: two processes saving two signatures at once each chose the same
        data file, and the index could then name the one's code for the other's signature."""
        folder = claims_dir()
        index_lock = None if folder is None else os.path.join(
            folder, hashlib.sha256(self.kernel.encode()).hexdigest()[:24] + ".index-lock")
        try:
            with contextlib.suppress(OSError), _locked(index_lock):
                super().save_overload(sig, data)  # type: ignore[no-untyped-call]
        finally:
            release(self.claim_path(sig))


class _ReleaseOnError(event.Listener):
    """Gives back the claim of a dcbrl kernel whose compile raised (numba saves nothing then,
    so `KernelCache.save_overload`, which gives it back otherwise, is not called). A listener
    of numba's compile events (its public event API), registered once, at the first claim."""

    registered = False

    @classmethod
    def register(cls) -> None:
        with _HELD_LOCK:
            if not cls.registered:
                event.register("numba:compile", cls())  # type: ignore[no-untyped-call]
                cls.registered = True

    def on_start(self, ev: event.Event) -> None:
        pass

    def on_end(self, ev: event.Event) -> None:
        dispatcher = ev.data.get("dispatcher")
        cache, args = getattr(dispatcher, "_cache", None), tuple(ev.data.get("args", ()))
        # (a compile that succeeded has added its overload before the event ends; numba 0.68's
        # `Event.is_failed` is true when there is no error, so it is not read)
        if isinstance(cache, KernelCache) and args not in dispatcher.overloads:
            release(cache.claim_path(args))


def enable_cache(dispatcher: Any) -> Any:
    """Give a numba dispatcher dcbrl's cache (what ``cache=True`` does with numba's own, without
    changing numba's settings for other code); without a usable folder, no disk cache."""
    if not hasattr(dispatcher, "py_func"):  # NUMBA_DISABLE_JIT: a plain function
        return dispatcher
    # numba raises RuntimeError when no locator applies (no folder to read or write): the
    # kernel then compiles in every process
    with contextlib.suppress(RuntimeError):
        dispatcher._cache = KernelCache(dispatcher.py_func)
    return dispatcher
