"""Compiled kernels that keep their Python signatures, cached on disk, safe to switch off.

- `dcbrl._jit.cache`: where compiled code is kept (a folder per source version and pipeline,
  also read-only), for dcbrl's kernels only;
- `dcbrl._jit.passes`: dcbrl's compiler passes (NamedTuples at no reference-counting cost);
- `dcbrl._jit.dispatch`: the decorators, and calling compiled code without numba's dispatch;
- `dcbrl._jit.aside`: a caller's callees compiled in a second process while it compiles.

``DCBRL_JIT=stock`` compiles every kernel with numba's own pipeline (its cache kept apart).
"""

from dcbrl._jit.cache import PACKAGE, KernelLocator, cache_dir, kernel_sources
from dcbrl._jit.dispatch import (
    PIPELINE,
    compiled_for,
    ensure_compiled,
    jit,
    jit_inline,
    jit_nogil,
    type_key,
    ufunc,
)
from dcbrl._jit.passes import Compiler, borrowed_names

__all__ = ["PACKAGE", "PIPELINE", "Compiler", "KernelLocator", "borrowed_names", "cache_dir",
           "compiled_for", "ensure_compiled", "jit", "jit_inline", "jit_nogil", "kernel_sources",
           "type_key", "ufunc"]
