"""Callees compiled in a second process while this one compiles their caller.

numba compiles a kernel's callees one after another inside the caller's typing, on one core.
`compiled_aside(calls)` starts a helper process that compiles `calls` (kernels the caller calls
apart, each with arguments of the types the caller passes) into the shared cache while this
process compiles the caller. Every compile is claimed (`dcbrl._jit.cache.claim`), so each
kernel is compiled once: the helper skips one this process is compiling, and this process,
reaching a callee the helper is compiling, waits for it and loads the code it saved. A callee
whose listed types differ from the caller's is only compiled twice, never wrong, and a helper
that fails costs nothing but its core.

The helper is ``python -m dcbrl._jit.aside``; it reads the calls from its standard input as a
pickle written by this module in the parent process (never a file a user gives).
``DCBRL_COMPILE_ASIDE=0`` switches it off (where other processes already use every core).
"""

from __future__ import annotations

import contextlib
import importlib
import os
import pickle
import subprocess
import sys
import threading
from collections.abc import Iterator, Sequence
from typing import Any

from dcbrl._jit.cache import PACKAGE, claim, claims_dir, release

#: A callee to compile: the kernel (a dcbrl dispatcher) and arguments of the caller's types.
Call = tuple[Any, tuple[Any, ...]]


def usable_cores() -> int:
    """The CPU cores this process may run on."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


@contextlib.contextmanager
def compiled_aside(calls: Sequence[Call]) -> Iterator[None]:
    """For the block (the caller's compile), a helper process compiles `calls` in their order;
    none without claims (a read-only cache or no file locks) or with a single core."""
    if (not calls or claims_dir() is None or usable_cores() < 2
            or os.environ.get("DCBRL_COMPILE_ASIDE", "1").strip() == "0"):
        yield
        return
    payload = pickle.dumps([(kernel.py_func.__module__, kernel.py_func.__qualname__, args)
                            for kernel, args in calls])
    # the same dcbrl (first on the path), hence the same cache folder, as this process
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(PACKAGE.parent),
                                           *filter(None, [os.environ.get("PYTHONPATH")])]))
    helper = subprocess.Popen(
        [sys.executable, "-W", "ignore", "-m", "dcbrl._jit.aside"], stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)

    def feed() -> None:  # (in a thread: the helper reads once it has imported dcbrl)
        with contextlib.suppress(OSError), helper.stdin as stdin:  # type: ignore[union-attr]
            stdin.write(payload)

    feeder = threading.Thread(target=feed, name="dcbrl-aside-feed", daemon=True)
    feeder.start()
    try:
        yield
    finally:
        helper.kill()  # (what it has saved is whole: numba writes a file aside, then renames)
        helper.wait()
        feeder.join()


def compile_calls(calls: Sequence[tuple[str, str, tuple[Any, ...]]]) -> int:
    """Compile each (module, kernel name, arguments) not in the cache and not claimed by another
    process, into the cache; returns how many this process compiled."""
    compiled = 0
    for module, name, args in calls:
        kernel = getattr(importlib.import_module(module), name)
        sig = tuple(kernel.typeof_pyval(a) for a in args)
        claim_path = getattr(kernel._cache, "claim_path", None)  # (a dcbrl kernel's cache)
        path = claim_path(sig) if claim_path is not None else None
        if path is None or not claim(path, wait=False):
            continue  # (another process is compiling it)
        try:
            if kernel._cache.load_overload(sig, kernel.targetctx) is None:
                kernel.compile(sig)
                compiled += 1
        finally:
            release(path)
    return compiled


def main() -> None:
    """The helper: the calls from standard input (`compiled_aside`), compiled in order."""
    compile_calls(pickle.loads(sys.stdin.buffer.read()))  # (written by our parent)


if __name__ == "__main__":
    main()
