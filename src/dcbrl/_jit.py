"""Typed wrappers around numba's decorators: compiled kernels that keep their Python signatures.

Kernels are cached on disk, so each compiles once per machine and type signature (the first
run of a fresh install pays the compilation; README, "First run"). numba checks a cached kernel
against its own source file only, not against the kernels it calls; so the cache lives in a
folder named by a hash of the sources the kernels are built from (every source but the
command line's and the experiment plumbing's, `NOT_IN_KERNELS`), and any change of one of them
starts a fresh cache. Inside it a kernel is found by its module's path in the package
(`PackageCacheLocator`), so another checkout of the same sources reuses the cache. The folder
is ``$DCBRL_CACHE_DIR``, else ``$XDG_CACHE_HOME/dcbrl`` or ``~/.cache/dcbrl``, else the temp
dir; ``$NUMBA_CACHE_DIR``, when set, is used as it is (numba's own layout).

Every kernel compiles with numba's nopython pipeline plus two passes after type inference
(`ShareStructures`, `HoistFieldReads`), so that the per-step kernels can take NamedTuples
(`TeamState`, `EnvSpec`, ...) at no cost: numba reference-counts each array a variable binds
(two atomic operations), and without the passes every call of an inlined kernel copied its
tuple arguments (every array counted) and every ``team.q`` in the step loop counted again.
With them, a NamedTuple argument is the caller's tuple and its fields are read once, where it
is bound; and with `BorrowingLower`, a variable bound once to an argument, a field or a view of
one (``q[n]`` of an argument's ``q``) takes no count. What still counts per step: views of the
loop's own arrays (its buffers, allocated in the kernel, as ``buf.message[n]``), so per-step
code indexes those in place (``message[n, 0]``, or pass the array and n).
"""

from __future__ import annotations

import functools
import hashlib
import inspect
import os
import tempfile
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar, cast

import numba
import numpy as np
from numba.core import ir, lowering, sigutils, types
from numba.core.caching import CacheImpl, UserProvidedCacheLocator
from numba.core.compiler import CompilerBase, DefaultPassBuilder
from numba.core.compiler_machinery import FunctionPass, PassManager, register_pass
from numba.core.ir_utils import build_definitions, replace_var_names
from numba.core.typed_passes import InlineOverloads, NativeLowering, NopythonTypeInference
from numba.extending import overload

Fn = TypeVar("Fn", bound=Callable[..., Any])


#: The package's folder: the root of the paths that name its kernels in the cache.
PACKAGE = Path(__file__).resolve().parent
#: Modules no kernel module imports (`tests/test_jit.py` checks it): the command line and the
#: experiment plumbing (store, report, figures, backends). Left out of the cache's key, so that
#: editing them does not recompile the kernels; every other source is in the key. A name
#: ending in "/" is a folder: every module in it.
NOT_IN_KERNELS = (
    "cli.py", "experiments/backends.py", "experiments/jobs.py", "experiments/plots.py",
    "experiments/report.py", "experiments/runner.py", "experiments/stats.py",
    "experiments/store.py", "experiments/studies/",
)


def _in_key(name: str) -> bool:
    """Whether the package source `name` (a path inside the package) is in the cache's key."""
    return not any(name == left or (left.endswith("/") and name.startswith(left))
                   for left in NOT_IN_KERNELS)


def _cache_dir() -> str:
    """The folder of the kernels' cache, named by a hash of the sources they are built from."""
    digest = hashlib.sha256()
    for path in sorted(PACKAGE.rglob("*.py")):
        name = path.relative_to(PACKAGE).as_posix()
        if _in_key(name):
            digest.update(name.encode() + b"\0" + path.read_bytes())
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


class PackageCacheLocator(UserProvidedCacheLocator):
    """Where numba caches a dcbrl kernel: the cache folder plus the kernel's module path inside
    the package, not a hash of its absolute path (numba's default), so that another checkout
    or install of the same sources reuses the cache instead of compiling again."""

    def __init__(self, py_func: Callable[..., Any], py_file: str) -> None:
        super().__init__(py_func, py_file)  # type: ignore[no-untyped-call]
        inside = Path(py_file).resolve().parent.relative_to(PACKAGE).parts
        self._cache_path = os.path.join(numba.config.CACHE_DIR,  # type: ignore[attr-defined]
                                        "-".join(("dcbrl", *inside)))

    @classmethod
    def from_function(cls, py_func: Callable[..., Any], py_file: str) -> Any:
        if not Path(py_file).resolve().is_relative_to(PACKAGE):
            return None
        return super().from_function(py_func, py_file)  # type: ignore[no-untyped-call]


if not os.environ.get("NUMBA_CACHE_DIR"):
    numba.config.CACHE_DIR = _cache_dir()  # type: ignore[attr-defined]
    if PackageCacheLocator not in CacheImpl._locator_classes:
        CacheImpl._locator_classes.insert(0, PackageCacheLocator)


def _holds_arrays(ty: types.Type) -> bool:
    """Whether a (nested) tuple type has reference-counted members (arrays, generators)."""
    if isinstance(ty, types.BaseTuple):
        return any(_holds_arrays(t) for t in cast(Any, ty).types)
    return bool(ty.is_internal and isinstance(ty, (types.Array, types.NumPyRandomGeneratorType)))


@register_pass(mutates_CFG=False, analysis_only=False)  # type: ignore[no-untyped-call]
class ShareStructures(FunctionPass):
    """Let an inlined kernel read its caller's NamedTuples instead of copies of them.

    Inlining `f(team)` binds f's parameter by a copy ``team.1 = team``, and numba reference-counts
    every array of a copied tuple (an atomic increment and decrement each: 13 arrays for a
    `TeamState`), once per call and step; LLVM's pruning cannot pair them up across the branches
    and loops between. A NamedTuple is immutable, so when both names are bound once the copy is
    the same value: this pass renames its uses to the original and drops the copy.
    """

    _name = "dcbrl_share_structures"

    def __init__(self) -> None:
        FunctionPass.__init__(self)  # type: ignore[no-untyped-call]

    def run_pass(self, state: Any) -> bool:
        blocks, typemap = state.func_ir.blocks, state.typemap
        bound: dict[str, int] = {}
        for block in blocks.values():
            for stmt in block.find_insts(ir.Assign):
                bound[stmt.target.name] = bound.get(stmt.target.name, 0) + 1
        alias: dict[str, str] = {}
        for block in blocks.values():
            for stmt in block.find_insts(ir.Assign):
                dst, src = stmt.target.name, stmt.value
                if (isinstance(src, ir.Var) and bound[dst] == 1 and bound.get(src.name) == 1
                        and typemap.get(dst) == typemap.get(src.name)
                        and _holds_arrays(typemap[dst])):
                    alias[dst] = src.name
        if not alias:
            return False
        for block in blocks.values():
            block.body = [stmt for stmt in block.body
                          if not (isinstance(stmt, ir.Assign) and stmt.target.name in alias)]
        replace_var_names(blocks, alias)  # type: ignore[no-untyped-call]
        state.func_ir._definitions = build_definitions(blocks)  # type: ignore[no-untyped-call]
        return True


#: The pure reads of a tuple that `HoistFieldReads` moves: ``t.field``, ``t[i]``, unpacking.
_TUPLE_READS = ("getattr", "static_getitem", "exhaust_iter")


@register_pass(mutates_CFG=False, analysis_only=False)  # type: ignore[no-untyped-call]
class HoistFieldReads(FunctionPass):
    """Read each field of a NamedTuple once, where the tuple is bound, not at every step.

    An inlined per-step kernel reads ``team.q`` inside the caller's loop, and numba counts a
    reference (two atomic operations) for every array it binds, at every step. A NamedTuple
    bound once never changes, so its field reads (``getattr``, ``static_getitem``, unpacking,
    themselves bound once) move to just after the tuple's binding: outside the loop; so do
    tuples packed from such reads (``a, b = t.a, t.b``), after the last of them.
    """

    _name = "dcbrl_hoist_field_reads"

    def __init__(self) -> None:
        FunctionPass.__init__(self)  # type: ignore[no-untyped-call]

    def run_pass(self, state: Any) -> bool:
        blocks, typemap = state.func_ir.blocks, state.typemap
        bound: dict[str, int] = {}
        for block in blocks.values():
            for stmt in block.find_insts(ir.Assign):
                bound[stmt.target.name] = bound.get(stmt.target.name, 0) + 1

        def sources(stmt: Any) -> list[str] | None:
            """The once-bound variables a movable read depends on, or None if it is not one."""
            if not isinstance(stmt, ir.Assign):
                return None
            value, out = stmt.value, typemap.get(stmt.target.name)
            if not (isinstance(value, ir.Expr) and bound.get(stmt.target.name) == 1
                    and (isinstance(out, types.Array) or _holds_arrays(out))):
                return None
            if value.op == "build_tuple":  # ``a, b = t.a, t.b``: the pair of reads, packed
                names = [item.name for item in value.items]
            elif value.op in _TUPLE_READS and isinstance(typemap.get(value.value.name),
                                                          types.BaseTuple):
                names = [value.value.name]
            else:
                return None
            return names if all(bound.get(name) == 1 for name in names) else None

        changed = False
        for _ in range(8):  # nested fields: team.cases, then .cb, then .present
            where = {stmt.target.name: (label, stmt) for label, block in blocks.items()
                     for stmt in block.find_insts(ir.Assign)}
            moved = False
            for block in blocks.values():
                for stmt in list(block.body):
                    names = sources(stmt)
                    if names is None or len({where[name][0] for name in names}) != 1:
                        continue
                    home = blocks[where[names[0]][0]].body
                    after = max(home.index(where[name][1]) for name in names)
                    if home is block.body and block.body.index(stmt) == after + 1:
                        continue
                    block.body.remove(stmt)
                    after = max(home.index(where[name][1]) for name in names)
                    home.insert(after + 1, stmt)
                    where[stmt.target.name] = (where[names[0]][0], stmt)
                    moved = changed = True
            if not moved:
                break
        if changed:
            state.func_ir._definitions = build_definitions(blocks)  # type: ignore[no-untyped-call]
        return changed


@register_pass(mutates_CFG=False, analysis_only=False)  # type: ignore[no-untyped-call]
class ShareStructuresAgain(ShareStructures):
    """`ShareStructures` once more after numba inlines ``overload(inline="always")`` bodies
    (`dcbrl.envs.world`'s per-world dispatch), which arrive with their own tuple copies."""

    _name = "dcbrl_share_structures_again"


@register_pass(mutates_CFG=False, analysis_only=False)  # type: ignore[no-untyped-call]
class HoistFieldReadsAgain(HoistFieldReads):
    """`HoistFieldReads` once more after the inlined overload bodies (as above)."""

    _name = "dcbrl_hoist_field_reads_again"


def _share_inline_memo() -> bool:
    """Make numba's IR inliner copy a callee once, not once per block (compile time only).

    `InlineWorker.inline_ir` deep-copies the callee's IR block by block, each with a memo of
    its own, so every block copies the callee's whole scope (all its variables) again: for the
    loop's nested inlined kernels most of the compile time. One memo for all the blocks copies
    the scope once; the blocks' copies are the same (the inliner then renames every variable
    into the caller's scope). Applied only where numba's source is the one this was written
    against (checked by text); elsewhere numba is left as it is. Returns whether it applied."""
    from numba.core import inline_closurecall

    worker = inline_closurecall.InlineWorker
    if getattr(worker.inline_ir, "_dcbrl_shared_memo", False):
        return True
    old = ("            for block_label, block in the_ir.blocks.items():\n"
           "                new_block = copy.deepcopy(the_ir.blocks[block_label])\n")
    new = ("            memo = {}\n"
           "            for block_label, block in the_ir.blocks.items():\n"
           "                new_block = copy.deepcopy(the_ir.blocks[block_label], memo)\n")
    source = inspect.getsource(worker.inline_ir)
    if source.count(old) != 1:
        return False
    namespace: dict[str, Any] = {}
    code = compile(textwrap.dedent(source.replace(old, new)), inline_closurecall.__file__, "exec")
    exec(code, vars(inline_closurecall), namespace)  # numba's own function, one line changed
    namespace["inline_ir"]._dcbrl_shared_memo = True
    worker.inline_ir = namespace["inline_ir"]  # type: ignore[method-assign]
    return True


SHARED_INLINE_MEMO = _share_inline_memo()


def _basic_index(ty: types.Type) -> bool:
    """Whether an index type selects a view (integers and slices), not a copy (fancy indexing)."""
    if isinstance(ty, types.BaseTuple):
        return all(_basic_index(t) for t in cast(Any, ty).types)
    return isinstance(ty, (types.Integer, types.SliceType))


def _basic_constant(index: Any) -> bool:
    """`_basic_index` for a constant index (``static_getitem``)."""
    if isinstance(index, tuple):
        return all(_basic_constant(i) for i in index)
    return isinstance(index, (int, slice)) and not isinstance(index, bool)


def borrowed_names(func_ir: Any, typemap: dict[str, types.Type]) -> set[str]:
    """The variables whose value lives at least as long as the call, so need no reference of
    their own: each is bound once, to an argument or to what a borrowed value holds (a tuple's
    field, an array's view by integers and slices, the same value under another name, a tuple
    or NamedTuple packed from borrowed values and scalars)."""
    bound: dict[str, int] = {}
    assigns = []
    for block in func_ir.blocks.values():
        for stmt in block.find_insts(ir.Assign):
            bound[stmt.target.name] = bound.get(stmt.target.name, 0) + 1
            assigns.append(stmt)
    out: set[str] = set()

    def _held(name: str) -> bool:
        """A tuple item that needs no count of its own: borrowed, or not counted at all."""
        return name in out or isinstance(typemap.get(name), (types.Number, types.Boolean))

    changed = True
    while changed:  # to a fixed point: a field of a field of an argument, in any block order
        changed = False
        for stmt in assigns:
            name, value = stmt.target.name, stmt.value
            if name in out or bound[name] != 1:
                continue
            if isinstance(value, ir.Arg):
                ok = True
            elif isinstance(value, ir.Var):
                ok = value.name in out
            elif isinstance(value, ir.Expr) and value.op == "build_tuple":
                ok = all(_held(item.name) for item in value.items)
            elif (isinstance(value, ir.Expr) and value.op == "call" and not value.kws
                  and value.vararg is None
                  and isinstance(typemap.get(value.func.name), types.NamedTupleClass)):
                ok = all(_held(arg.name) for arg in value.args)  # a NamedTuple of them
            elif isinstance(value, ir.Expr) and value.op in ("getattr", "exhaust_iter"):
                ok = (value.value.name in out
                      and isinstance(typemap.get(value.value.name), types.BaseTuple))
            elif isinstance(value, ir.Expr) and value.op in ("getitem", "static_getitem"):
                base = typemap.get(value.value.name)
                if isinstance(base, types.BaseTuple) and value.op == "static_getitem":
                    ok = value.value.name in out and isinstance(value.index, int)
                elif isinstance(base, types.Array) and isinstance(typemap.get(name), types.Array):
                    ok = value.value.name in out and (
                        _basic_index(typemap[value.index.name]) if value.op == "getitem"
                        else _basic_constant(value.index))
                else:
                    ok = False
            else:
                ok = False
            if ok:
                out.add(name)
                changed = True
    return out


class BorrowingLower(lowering.Lower):
    """numba's lowering, where values that live as long as the call are borrowed, not counted.

    numba counts a reference (two atomic operations, a call each) for every array a variable
    binds: each argument's arrays on entry (116 for a call with a `TeamState`), each field read
    of a tuple, each view ``a[n]``; LLVM's pruning removes the pairs only within simple control
    flow. The caller holds a call's arguments until it returns, so a variable bound once to an
    argument, or to a field or a view of a borrowed value (`borrowed_names`), cannot outlive
    what it reads: it is bound without a count and released without one. A borrowed value that
    escapes is counted where it escapes, as numba always does: returned (the return's cast),
    packed into a tuple, stored in a container, bound again under a rebound name."""

    def pre_lower(self) -> None:
        super().pre_lower()  # type: ignore[no-untyped-call]
        self._borrowed = borrowed_names(self.func_ir, self.fndesc.typemap)
        self._uncounted = False

    def incref(self, typ: Any, val: Any) -> None:
        if not self._uncounted:
            super().incref(typ, val)  # type: ignore[no-untyped-call]

    def decref(self, typ: Any, val: Any) -> None:
        if not self._uncounted:
            super().decref(typ, val)  # type: ignore[no-untyped-call]

    def lower_assign(self, ty: Any, inst: Any) -> Any:
        if inst.target.name not in self._borrowed:
            return super().lower_assign(ty, inst)  # type: ignore[no-untyped-call]
        nrt = self.context.nrt  # the field read's or the view's own count happens in there
        self._uncounted = True
        nrt.incref = lambda *args: None
        try:
            return super().lower_assign(ty, inst)  # type: ignore[no-untyped-call]
        finally:
            del nrt.incref
            self._uncounted = False

    def storevar(self, value: Any, name: str, argidx: int | None = None) -> None:
        self._uncounted = name in self._borrowed  # no release of a borrowed old value
        try:
            super().storevar(value, name, argidx)  # type: ignore[no-untyped-call]
        finally:
            self._uncounted = False

    def delvar(self, name: str) -> None:
        if name not in self._borrowed:
            super().delvar(name)  # type: ignore[no-untyped-call]


@register_pass(mutates_CFG=True, analysis_only=False)  # type: ignore[no-untyped-call]
class BorrowingLowering(NativeLowering):
    """numba's native lowering with `BorrowingLower`."""

    _name = "dcbrl_borrowing_lowering"

    @property
    def lowering_class(self) -> type:
        return BorrowingLower


class _Compiler(CompilerBase):
    """numba's nopython pipeline with `ShareStructures` and `HoistFieldReads` after typing,
    and again after the inlining of overloads."""

    def define_pipelines(self) -> list[PassManager]:
        pm: PassManager = DefaultPassBuilder.define_nopython_pipeline(  # type: ignore[no-untyped-call]
            self.state)
        pm.add_pass_after(HoistFieldReads, NopythonTypeInference)  # type: ignore[no-untyped-call]
        pm.add_pass_after(ShareStructures, NopythonTypeInference)  # type: ignore[no-untyped-call]
        pm.add_pass_after(HoistFieldReadsAgain, InlineOverloads)  # type: ignore[no-untyped-call]
        pm.add_pass_after(ShareStructuresAgain, InlineOverloads)  # type: ignore[no-untyped-call]
        pm.passes = [(BorrowingLowering, "native lowering, borrowed values")
                     if cls is NativeLowering else (cls, what) for cls, what in pm.passes]
        pm.finalize()  # type: ignore[no-untyped-call]
        return [pm]


def jit(fn: Fn) -> Fn:
    """Compile `fn` in nopython mode (callable from Python and from other kernels)."""
    return cast(Fn, numba.njit(cache=True, pipeline_class=_Compiler)(fn))


def jit_nogil(fn: Fn) -> Fn:
    """`jit`, releasing the GIL while it runs: for whole-world kernels run on parallel threads."""
    return cast(Fn, numba.njit(cache=True, nogil=True, pipeline_class=_Compiler)(fn))


def jit_inline(fn: Fn) -> Fn:
    """`jit`, inlined into compiled callers: for the small per-step kernels of the hot loop,
    where a call's argument passing costs more than the work."""
    return cast(Fn, numba.njit(cache=True, inline="always", pipeline_class=_Compiler)(fn))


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
        built: list[Callable[..., Any]] = []

        @functools.wraps(fn)
        def call(*args: Any) -> Any:
            if not built:
                built.append(numba.vectorize([signature], cache=True)(fn))  # type: ignore[no-untyped-call]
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
    namespace: dict[str, Any] = {"_rule": numba.njit(cache=True)(fn)}
    # a fixed template over fn's own parameter names: no user input reaches it
    exec(source, namespace)
    return cast(Callable[..., Any], namespace[fn.__name__])
