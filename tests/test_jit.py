"""The kernels' compiler pipeline (`dcbrl._jit`): inlined kernels share their caller's tuples."""

from __future__ import annotations

import re
from typing import Any, NamedTuple

import numba
import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import _Compiler


class Three(NamedTuple):
    a: NDArray[np.float64]
    b: NDArray[np.float64]
    c: NDArray[np.float64]  #: never read: a copy of the tuple still counts its references


def _inner(t: Three, i: int) -> float:
    out = 0.0
    for j in range(i):  # a loop and branches, with a view made and dropped: pruning fails here
        if j % 2:
            out += t.a[j:].sum()
        else:
            out += t.b[j]
    return out


def _outer(t: Three, n: int) -> float:
    total = 0.0
    for i in range(n):
        total += INNER(t, i % 3)
    return total


INNER: Any = None


def _compiled(pipeline: type | None) -> tuple[float, int]:
    """_outer, calling the inlined _inner, compiled by `pipeline` (None: numba's own): its
    result and the NRT_incref calls left in its LLVM IR."""
    global INNER
    opts: dict[str, Any] = {} if pipeline is None else {"pipeline_class": pipeline}
    INNER = numba.njit(inline="always", **opts)(_inner)
    outer = numba.njit(**opts)(_outer)
    result = float(outer(Three(np.arange(3.0), np.ones(3), np.ones(2)), 7))
    ir = next(iter(outer.inspect_llvm().values()))
    return result, len(re.findall(r"call void @NRT_incref", ir))


def test_inlined_kernels_share_the_callers_tuples_with_the_same_result() -> None:
    plain, plain_increfs = _compiled(None)
    shared, shared_increfs = _compiled(_Compiler)
    expected = sum(_inner(Three(np.arange(3.0), np.ones(3), np.ones(2)), i % 3) for i in range(7))
    assert shared == plain == expected
    assert shared_increfs < plain_increfs
