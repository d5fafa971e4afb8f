"""dcbrl's compiler passes: NamedTuple arguments at no reference-counting cost (pipeline "dcbrl").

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

These rest on numba's internals (its IR, its lowering's reference counting, its inliner), so
the package pins numba to the tested range, ``DCBRL_JIT=stock`` compiles with numba's own
pipeline instead (`dcbrl._jit.dispatch`), the real kernels run under numba's allocation
statistics (`tests/experiments/test_kernel_memory.py`) and against the same source run as plain
Python (`tests/test_jit.py`). Nothing here changes numba for other code: the inliner's shared
memo (`shared_inline_memo`) is in force only while dcbrl's pipeline compiles.
"""

from __future__ import annotations

import contextlib
import inspect
import textwrap
from collections.abc import Callable, Iterator
from typing import Any, cast

from numba.core import ir, lowering, types
from numba.core.compiler import CompilerBase, DefaultPassBuilder
from numba.core.compiler_machinery import FunctionPass, PassManager, register_pass
from numba.core.ir_utils import build_definitions, replace_var_names
from numba.core.typed_passes import InlineOverloads, NativeLowering, NopythonTypeInference


def _holds_arrays(ty: types.Type) -> bool:
    """Whether a (nested) tuple type has reference-counted members (arrays, generators)."""
    if isinstance(ty, types.BaseTuple):
        return any(_holds_arrays(t) for t in cast(Any, ty).types)
    return bool(ty.is_internal and isinstance(ty, (types.Array, types.NumPyRandomGeneratorType)))


def bindings(blocks: dict[int, Any]) -> dict[str, int]:
    """How many times each variable of a function's IR blocks is assigned ("bound once" is
    what every pass here relies on)."""
    bound: dict[str, int] = {}
    for block in blocks.values():
        for stmt in block.find_insts(ir.Assign):
            bound[stmt.target.name] = bound.get(stmt.target.name, 0) + 1
    return bound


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
        bound = bindings(blocks)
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

    One pass over the blocks, each statement placed once (no list search: numba's IR
    statements compare by structure, and searching the bodies was 7 % of the training kernel's
    compile); a moved read keeps its order among the reads of the same tuple.
    """

    _name = "dcbrl_hoist_field_reads"

    def __init__(self) -> None:
        FunctionPass.__init__(self)  # type: ignore[no-untyped-call]

    def run_pass(self, state: Any) -> bool:
        blocks, typemap = state.func_ir.blocks, state.typemap
        bound = bindings(blocks)
        defined = {stmt.target.name: (label, stmt) for label, block in blocks.items()
                   for stmt in block.find_insts(ir.Assign)}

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
            ok = all(bound.get(name) == 1 and name in defined for name in names)
            return names if ok else None

        # where each variable ends up: a movable read goes to the block of its sources (which
        # may have moved themselves: team.cases, then .cb, then .present), others stay
        home: dict[str, int] = {}
        movable: dict[str, list[str]] = {}

        def place(name: str) -> int:
            if name not in home:
                label, stmt = defined[name]
                home[name] = label  # (provisional: guards a cycle)
                names = sources(stmt)
                if names is not None:
                    labels = {place(source) for source in names}
                    if len(labels) == 1:
                        movable[name] = names
                        home[name] = labels.pop()
            return home[name]

        for name in defined:
            place(name)
        if not movable:
            return False
        # each block's statements in order, every moved read emitted right after the last of
        # its sources (one pass: each waits on the sources not yet emitted)
        waiting: dict[str, list[str]] = {}
        missing: dict[str, int] = {}
        for name, names in movable.items():
            missing[name] = len(set(names))
            for source in set(names):
                waiting.setdefault(source, []).append(name)
        changed = False
        for label, block in blocks.items():
            body: list[Any] = []
            for stmt in block.body:
                if isinstance(stmt, ir.Assign) and stmt.target.name in movable:
                    continue
                pending = [stmt]
                while pending:  # the statement, then each read it completes, depth first
                    done = pending.pop()
                    body.append(done)
                    ready = []
                    for reader in (waiting.get(done.target.name, ())
                                   if isinstance(done, ir.Assign) else ()):
                        missing[reader] -= 1
                        if missing[reader] == 0 and home[reader] == label:
                            ready.append(defined[reader][1])
                    pending.extend(reversed(ready))
            changed = changed or [id(s) for s in body] != [id(s) for s in block.body]
            block.body = body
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
    bound = bindings(func_ir.blocks)
    assigns = [stmt for block in func_ir.blocks.values() for stmt in block.find_insts(ir.Assign)]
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


def _shared_memo_inliner() -> Callable[..., Any] | None:
    """numba's `InlineWorker.inline_ir` with one memo for the deep copy of all the callee's
    blocks, not one per block, or None where numba's source is not the one this was written
    against (checked by text: the pipeline then compiles as numba does, only slower).

    numba copies a callee block by block, each with a memo of its own, so every block copies
    the callee's whole scope (all its variables) again: for the loop's nested inlined kernels
    most of the compile time. One memo for all the blocks copies the scope once; the blocks'
    copies are the same (the inliner then renames every variable into the caller's scope)."""
    from numba.core import inline_closurecall

    old = ("            for block_label, block in the_ir.blocks.items():\n"
           "                new_block = copy.deepcopy(the_ir.blocks[block_label])\n")
    new = ("            memo = {}\n"
           "            for block_label, block in the_ir.blocks.items():\n"
           "                new_block = copy.deepcopy(the_ir.blocks[block_label], memo)\n")
    source = inspect.getsource(inline_closurecall.InlineWorker.inline_ir)
    if source.count(old) != 1:
        return None
    namespace: dict[str, Any] = {}
    code = compile(textwrap.dedent(source.replace(old, new)), inline_closurecall.__file__, "exec")
    exec(code, vars(inline_closurecall), namespace)  # numba's own function, one line changed
    return cast(Callable[..., Any], namespace["inline_ir"])


_SHARED_MEMO_INLINE_IR = _shared_memo_inliner()
_depth = 0  # nesting of dcbrl compiles (numba's compiler lock makes them one thread's)


@contextlib.contextmanager
def shared_inline_memo() -> Iterator[None]:
    """The shared-memo inliner in force for the duration of one (outermost) dcbrl compile,
    numba's own restored after it: other numba users never see it."""
    global _depth
    from numba.core.inline_closurecall import InlineWorker

    if _SHARED_MEMO_INLINE_IR is None:
        yield
        return
    original: Any = InlineWorker.__dict__["inline_ir"] if _depth == 0 else None
    if _depth == 0:
        InlineWorker.inline_ir = _SHARED_MEMO_INLINE_IR  # type: ignore[method-assign]
    _depth += 1
    try:
        yield
    finally:
        _depth -= 1
        if _depth == 0:
            InlineWorker.inline_ir = original  # type: ignore[method-assign]


class Compiler(CompilerBase):
    """numba's nopython pipeline with `ShareStructures` and `HoistFieldReads` after typing,
    and again after the inlining of overloads, lowered by `BorrowingLower`."""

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

    def _compile_core(self) -> Any:
        with shared_inline_memo():
            return super()._compile_core()  # type: ignore[no-untyped-call]
