"""The kernels' compiler pipeline (`dcbrl._jit`): inlined kernels share their caller's tuples."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path
from types import SimpleNamespace
from typing import Any, NamedTuple

import numba
import numpy as np
import pytest
from numpy.typing import NDArray

from dcbrl._jit import (
    PACKAGE,
    Compiler,
    KernelLocator,
    borrowed_names,
    cache_dir,
    compiled_for,
    jit,
    kernel_sources,
    type_key,
)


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
    shared, shared_increfs = _compiled(Compiler)
    expected = sum(_inner(Three(np.arange(3.0), np.ones(3), np.ones(2)), i % 3) for i in range(7))
    assert shared == plain == expected
    assert shared_increfs < plain_increfs


def _python(code: str, path: Path, **env: str) -> str:
    """Run `code` in a fresh interpreter with the package at `path` first; its stdout."""
    environ = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    environ.update(PYTHONPATH=str(path), **env)
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=environ, timeout=120, check=True)
    return done.stdout.strip()


def test_the_cache_key_holds_every_module_the_kernels_load() -> None:
    """`kernel_sources` is read from the import statements; what importing the kernel modules
    actually loads (a dynamic import included) must be inside it, and the plumbing outside."""
    key = {".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts).removesuffix(".__init__")
           for p in kernel_sources()}
    assert {"dcbrl.experiments.loop", "dcbrl.learners.step", "dcbrl.envs.world",
            "dcbrl._jit.passes", "dcbrl.learners.params"} <= key
    assert not {"dcbrl.cli", "dcbrl.experiments.report", "dcbrl.experiments.store",
                "dcbrl.integration.driver", "dcbrl.experiments.studies.faults"} & key
    code = ("import importlib, sys\n"
            f"for m in {sorted(key)!r}: importlib.import_module(m)\n"
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('dcbrl'))))")
    loaded = set(_python(code, PACKAGE.parent).split())
    assert "dcbrl.experiments.loop" in loaded
    assert loaded <= key, sorted(loaded - key)


def test_the_key_reads_import_statements_not_docstrings() -> None:
    from dcbrl._jit.cache import _imports

    source = ('"""Use it so:\n\n    from dcbrl.cli import main\n"""\n'
              "import numpy as np\n"
              "from dcbrl._jit import (\n    jit,  # a kernel decorator\n    type_key,\n)\n"
              "def f():\n    import dcbrl.envs.grid as grid, dcbrl.streams\n"
              "    from dcbrl.learners.params import LABELS as L\n")
    kernel, names = _imports(source)
    assert kernel
    assert {"dcbrl._jit", "dcbrl._jit.jit", "dcbrl._jit.type_key", "dcbrl.envs.grid",
            "dcbrl.streams", "dcbrl.learners.params.LABELS"} <= names
    assert not any(n.startswith("dcbrl.cli") for n in names)  # an example in a docstring
    assert _imports("from dcbrl._jit import PIPELINE, cache_dir\n")[0] is False  # no kernels


def test_the_cache_folder_depends_on_the_kernel_sources_not_on_where_they_are(
    tmp_path: Path,
) -> None:
    code = "import dcbrl._jit as j; print(j.cache_dir())"
    env = {"DCBRL_CACHE_DIR": str(tmp_path / "cache")}
    here = _python(code, PACKAGE.parent, **env)
    copy = tmp_path / "checkout"
    shutil.copytree(PACKAGE, copy / "dcbrl", ignore=shutil.ignore_patterns("__pycache__"))
    assert _python(code, copy, **env) == here  # another checkout: the same cache
    (copy / "dcbrl" / "experiments" / "report.py").write_text("# edited\n", encoding="utf-8")
    driver = copy / "dcbrl" / "integration" / "driver.py"
    driver.write_text(driver.read_text(encoding="utf-8") + "\n# edited\n", encoding="utf-8")
    assert _python(code, copy, **env) == here  # not kernel sources
    loop = copy / "dcbrl" / "experiments" / "loop.py"
    loop.write_text(loop.read_text(encoding="utf-8") + "\n# edited\n", encoding="utf-8")
    assert _python(code, copy, **env) != here  # a kernel source: a fresh cache
    assert _python(code, PACKAGE.parent, DCBRL_JIT="stock", **env) != here  # kept apart


def test_importing_dcbrl_changes_no_numba_setting_for_other_code(tmp_path: Path) -> None:
    """numba's cache folder, its cache locators and its inliner are what they were before the
    import: only dcbrl's own dispatchers use dcbrl's cache and passes."""
    code = ("import numba, numba.core.caching as c, numba.core.inline_closurecall as i\n"
            "before = (numba.config.CACHE_DIR, list(c.CacheImpl._locator_classes),"
            " i.InlineWorker.inline_ir)\n"
            "import dcbrl, dcbrl.experiments.loop\n"
            "after = (numba.config.CACHE_DIR, list(c.CacheImpl._locator_classes),"
            " i.InlineWorker.inline_ir)\n"
            "print(before == after)")
    assert _python(code, PACKAGE.parent, DCBRL_CACHE_DIR=str(tmp_path)) == "True"


def _read_only_python(code: str, folder: Path, **env: str) -> str:
    """`_python` with `folder` read-only: by its modes for a user, by a read-only bind mount in
    a private mount namespace for root (whom modes do not stop); skipped where neither works."""
    if os.geteuid() != 0:
        modes = {p: p.stat().st_mode for p in [folder, *folder.rglob("*")]}
        for p in modes:
            p.chmod(0o555 if p.is_dir() else 0o444)
        try:
            return _python(code, PACKAGE.parent, **env)
        finally:
            for p, mode in modes.items():
                p.chmod(mode)
    if shutil.which("unshare") is None:
        pytest.skip("no unshare for a read-only mount")
    script = (f'mount --bind "{folder}" "{folder}" && mount -o remount,bind,ro "{folder}" && '
              f'exec "{sys.executable}" -c "$0"')
    environ = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    environ.update(PYTHONPATH=str(PACKAGE.parent), **env)
    done = subprocess.run(["unshare", "-m", "sh", "-c", script, code], capture_output=True,
                          text=True, env=environ, timeout=120)
    if done.returncode != 0 and "mount" in done.stderr:
        pytest.skip(f"no read-only mount here: {done.stderr.strip()}")
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_a_warm_cache_on_a_read_only_folder_is_used_as_it_is(tmp_path: Path) -> None:
    """A kernel compiled into a cache that is then made read-only loads from it (no compile,
    no error); one not in it compiles, in memory, without failing on the folder."""
    env = {"DCBRL_CACHE_DIR": str(tmp_path / "cache")}
    code = ("from dcbrl.learners import tabular\n"
            "import numpy as np\n"
            "q = np.zeros((1, 2, 4)); q[0, 1, 2] = 3.0\n"
            "print(tabular.row_max(q, 0, 1), sum(tabular.row_max.stats.cache_hits.values()))")
    assert _python(code, PACKAGE.parent, **env) == "3.0 0"  # compiled and saved
    again = _read_only_python(code, tmp_path / "cache", **env)
    assert again == "3.0 1"  # loaded from the read-only cache
    other = _read_only_python(code.replace("np.zeros((1, 2, 4))",
                                           "np.zeros((1, 2, 4), np.float32)"),
                              tmp_path / "cache", **env)
    assert other == "3.0 0"  # a new signature: compiled in memory, nothing failed


def test_kernels_are_cached_by_their_path_in_the_package() -> None:
    from dcbrl.learners import tabular

    kernel: Any = tabular.row_max
    path = KernelLocator.from_function(kernel.py_func, tabular.__file__).get_cache_path()
    assert Path(path) == Path(cache_dir()) / "dcbrl-learners"


class Pair(NamedTuple):
    x: NDArray[np.float64]
    y: NDArray[np.float64]


def _reads(t: Pair, n: int) -> float:
    """Fields, views by integers and slices, a view of a view, in a loop with branches."""
    total = 0.0
    for i in range(n):
        row = t.x[i % t.x.shape[0]]
        if i % 2:
            total += row[1:].sum()
        else:
            total += t.y[i % t.y.shape[0]]
    return total


def _escapes(t: Pair) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Borrowed views that escape: returned, in a tuple."""
    v = t.x[0]
    return v, t.y[1:]


def _fancy(t: Pair, idx: NDArray[np.int64]) -> float:
    """A copy by fancy indexing: a new array, not a borrowed view."""
    picked = t.x[idx]
    return float(picked.sum())


def _pair() -> Pair:
    return Pair(np.arange(12.0).reshape(4, 3), np.arange(5.0))


def test_borrowed_values_give_the_same_results_and_lose_no_count() -> None:
    """BorrowingLower: field reads and views of arguments are not counted, with the same results,
    nothing leaked (numba's allocation statistics balance) and none released early: escaping
    views stay valid after their source is gone."""
    from numba.core.runtime import _nrt_python as _nrt
    from numba.core.runtime import rtsys

    reads = numba.njit(pipeline_class=Compiler)(_reads)
    escapes = numba.njit(pipeline_class=Compiler)(_escapes)
    fancy = numba.njit(pipeline_class=Compiler)(_fancy)
    idx = np.array([0, 2, 2])
    assert reads(_pair(), 9) == _reads(_pair(), 9)
    assert fancy(_pair(), idx) == _fancy(_pair(), idx)
    escapes(_pair())
    was_on = _nrt.memsys_stats_enabled()
    _nrt.memsys_enable_stats()
    try:
        before = rtsys.get_allocation_stats()
        for _ in range(50):
            reads(_pair(), 9)
            fancy(_pair(), idx)
            v, w = escapes(_pair())
            del v, w
        after = rtsys.get_allocation_stats()
    finally:
        if not was_on:
            _nrt.memsys_disable_stats()
    assert after.alloc - before.alloc == after.free - before.free
    assert after.mi_alloc - before.mi_alloc == after.mi_free - before.mi_free
    v, w = escapes(_pair())  # their source is gone: the views hold their own counts
    junk = [np.full(64, -1.0) for _ in range(100)]
    assert v.tolist() == [0.0, 1.0, 2.0] and w.tolist() == [1.0, 2.0, 3.0, 4.0]
    del junk
    ir = next(iter(reads.inspect_llvm().values()))
    plain = numba.njit(_reads)
    plain(_pair(), 9)
    plain_ir = next(iter(plain.inspect_llvm().values()))
    assert len(re.findall(r"call void @NRT_incref", ir)) < len(
        re.findall(r"call void @NRT_incref", plain_ir))


def test_borrowed_names_are_the_arguments_and_what_they_hold() -> None:
    """Only once-bound names reading an argument (fields, basic-index views, aliases) borrow;
    a fancy-indexed copy and a new array do not."""
    def f(t: Pair, idx: NDArray[np.int64]) -> float:
        row = t.x[1]
        copy = t.x[idx]
        fresh = np.zeros(3)
        return float(row[0] + copy[0, 0] + fresh[0])

    compiled = numba.njit(pipeline_class=Compiler)(f)
    compiled(_pair(), np.array([0]))
    cres = next(iter(compiled.overloads.values()))
    typed = cres.type_annotation  # the typed IR's blocks and types
    names = borrowed_names(SimpleNamespace(blocks=typed.blocks), typed.typemap)
    assert {"t", "idx", "row"} <= names
    assert not {"copy", "fresh"} & names


def _scaled(t: Three, k: float) -> float:
    return float(t.a.sum() * k + t.b[0])


def test_compiled_for_calls_the_compiled_code_without_dispatch() -> None:
    """`compiled_for` finds the overload of the arguments' types once it exists; before that,
    for other types, and for what is not a dispatcher it gives back what it was given."""
    kernel = jit(_scaled)
    t = Three(np.arange(3.0), np.ones(3), np.ones(2))
    assert compiled_for(kernel, t, 2.0) is kernel  # nothing compiled yet
    expected = kernel(t, 2.0)
    run = compiled_for(kernel, t, 2.0)
    assert run is not kernel and not hasattr(run, "overloads")
    other = Three(np.arange(4.0), np.full(3, 5.0), np.ones(1))  # the same types
    assert run(t, 2.0) == expected == _scaled(t, 2.0)
    assert run(other, 0.5) == kernel(other, 0.5) == _scaled(other, 0.5)
    ints = Three(np.arange(3), np.ones(3, np.int64), np.ones(2, np.int64))
    assert compiled_for(kernel, ints, 2.0) is kernel  # int64 arrays: not compiled for those

    def plain(t: Three, k: float) -> float:
        return k

    assert compiled_for(plain, t, 2.0) is plain


def test_type_key_tells_apart_what_numba_types_apart() -> None:
    """Equal keys for slices of one array and for equal structures of them; different keys
    for another dtype, dimension count, layout, a read-only array, another tuple class or an
    int beyond int64."""
    block = np.zeros((4, 3, 2))
    assert type_key(block[0]) == type_key(block[3])
    assert type_key(Three(block[0], block[1], block[2])) == type_key(Three(*block[1:]))
    frozen = np.zeros((3, 2))
    frozen.setflags(write=False)
    others = [block[0].astype(np.float32), block[0, 0], block[0].T, block[:, 0], frozen,
              (block[0], block[1], block[2])]
    assert all(type_key(other) != type_key(block[0]) for other in others)
    assert type_key((block[0], block[1], block[2])) != type_key(Three(*block[:3]))
    assert type_key(3) == type_key(2**62) != type_key(2**63)
    assert type_key(True) != type_key(1)
    assert type_key(np.zeros((3, 2))) == type_key(block[0])  # a base array and a view alike


def test_equal_type_keys_mean_equal_numba_types() -> None:
    """Soundness, the property `compiled_for`'s callers rely on: any two arrays of equal
    `type_key` have the same numba type (the key may be stricter: then the dispatcher runs)."""
    base = np.zeros((4, 6))
    frozen = base.copy()
    frozen.setflags(write=False)
    unaligned = np.zeros(8 * 24 + 1, np.uint8)[1:].view(np.float64)
    arrays = [base, base[1], base[:, 1], base[::2], base.T, np.asfortranarray(base), frozen,
              base.astype(np.float32), base.astype(">f8"), base.astype(np.int64), base[0, :1],
              np.zeros(6), np.zeros((2, 3, 4))[0], unaligned, np.zeros(0), np.zeros((0, 3))]
    def numba_type(a: NDArray[Any]) -> Any:
        try:
            return numba.typeof(a)
        except numba.core.errors.NumbaError:  # big-endian: numba has no type for it
            return "untyped"

    assert type_key(base.astype(">f8")) != type_key(base)
    for a in arrays:
        for b in arrays:
            if type_key(a) == type_key(b):
                assert numba_type(a) == numba_type(b), (a.dtype, a.shape, b.dtype, b.shape)


REFERENCE = """
import json, sys
from dcbrl.comms.config import ChannelConfig
from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.experiments.records import EvalSchedule
from dcbrl.learners import make_params
alg, values = sys.argv[1], json.loads(sys.argv[2])
res = train(load_scenario("paper"), alg, make_params(alg, values), [7], 30,
            ChannelConfig(delay=1, drop=0.2), evaluation=EvalSchedule(every=10, episodes=2))
r, e = res.records, res.evaluations
print(json.dumps([r.team_return.tolist(), r.messages.tolist(), r.cb_size.tolist(),
                  e.team_return.tolist(), e.steps.tolist()]))
"""


@pytest.mark.parametrize(("algorithm", "values"), [
    ("dcbrl", {"safety": "learned"}), ("ma-lql", {"safety": "sensed"}),
])
def test_the_compiled_kernel_gives_the_records_of_plain_python(
        algorithm: str, values: dict[str, Any], tmp_path: Path) -> None:
    """The real training loop compiled by the pipeline in force against the same source run as
    plain Python (``NUMBA_DISABLE_JIT=1``): dcbrl's passes change no number, and under
    ``DCBRL_JIT=stock`` (`make test-stock`) neither does numba's own pipeline (which, before
    `loop.Work`, dropped DCBRL's reused actions: `docs/decisions.md`, "Compile time")."""
    import json

    args = [algorithm, json.dumps(values)]
    env = {"DCBRL_CACHE_DIR": str(tmp_path / "unused")}
    plain = _python_args(REFERENCE, args, NUMBA_DISABLE_JIT="1", **env)
    compiled = _python_args(REFERENCE, args)
    assert json.loads(compiled) == json.loads(plain)


def _python_args(code: str, args: list[str], **env: str) -> str:
    """`_python` with command-line arguments, the package at its own place."""
    environ = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    environ.update(PYTHONPATH=str(PACKAGE.parent), **env)
    done = subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True,
                          env=environ, timeout=600, check=True)
    return done.stdout.strip().splitlines()[-1]


#: `tabular.row_max` on a small Q-table, in a fresh interpreter: its value, then the cache hits
_ROW_MAX = ("import numpy as np\n"
            "from dcbrl.learners import tabular\n"
            "q = np.zeros((1, 2, 4)); q[0, 1, 2] = 3.0\n"
            "print('calling', flush=True)\n"
            "print(tabular.row_max(q, 0, 1), sum(tabular.row_max.stats.cache_hits.values()))\n")


def _popen(code: str, **env: str) -> subprocess.Popen[str]:
    environ = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    environ.update(PYTHONPATH=str(PACKAGE.parent), **env)
    return subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=environ)


def test_a_kernel_another_process_is_compiling_is_waited_for_and_loaded(tmp_path: Path) -> None:
    """A process that misses a kernel another process has claimed waits for that one's claim
    and loads the code it saved (a cache hit), instead of compiling it a second time."""
    env = {"DCBRL_CACHE_DIR": str(tmp_path)}
    holder = _popen("import sys, numpy as np\n"
                    "from dcbrl._jit.cache import claim\n"
                    "from dcbrl.learners import tabular\n"
                    "k = tabular.row_max\n"
                    "sig = tuple(k.typeof_pyval(a) for a in (np.zeros((1, 2, 4)), 0, 1))\n"
                    "print(claim(k._cache.claim_path(sig), wait=False), flush=True)\n"
                    "sys.stdin.readline()\n"
                    "k.compile(sig)\n", **env)
    waiter = None
    try:
        assert holder.stdout is not None and holder.stdin is not None
        assert holder.stdout.readline().strip() == "True"  # claimed, not yet compiled
        waiter = _popen(_ROW_MAX, **env)
        assert waiter.stdout is not None
        assert waiter.stdout.readline().strip() == "calling"
        time.sleep(1.0)  # (unclaimed, the waiter would compile row_max itself meanwhile)
        holder.stdin.write("\n")
        holder.stdin.close()
        assert holder.wait(timeout=120) == 0
        out, _ = waiter.communicate(timeout=120)
        assert out.strip() == "3.0 1"  # loaded: the holder's code
    finally:
        for proc in (holder, waiter):
            if proc is not None and proc.poll() is None:
                proc.kill()


def test_a_compile_that_fails_gives_its_claim_back() -> None:
    """A kernel whose compile raises does not keep its claim (else every other process that
    needs that kernel would wait for this one to exit)."""
    from dcbrl._jit import cache as jit_cache
    from dcbrl.learners import tabular

    kernel: Any = tabular.row_max
    args = (np.zeros((2, 3)), 0, 1)  # a 2-d table: row_max reads [n, o, :], a typing error
    with pytest.raises(numba.TypingError):
        kernel(*args)
    path = kernel._cache.claim_path(tuple(kernel.typeof_pyval(a) for a in args))
    assert path is not None and os.path.exists(path)  # it was claimed
    assert path not in jit_cache._HELD


def test_the_helper_compiles_what_no_process_has_claimed(tmp_path: Path) -> None:
    """`compile_calls` (the helper of `dcbrl._jit.aside`) compiles a listed kernel into the
    cache, and leaves one that another process has claimed."""
    env = {"DCBRL_CACHE_DIR": str(tmp_path)}
    code = ("import numpy as np\n"
            "from dcbrl._jit.aside import compile_calls\n"
            "print(compile_calls([('dcbrl.learners.tabular', 'row_max',"
            " (np.zeros((1, 2, 4)), 0, 1))]))\n")
    assert _python(code, PACKAGE.parent, **env) == "1"
    assert _python(_ROW_MAX, PACKAGE.parent, **env).splitlines()[-1] == "3.0 1"  # saved
    holder = _popen("import sys, numpy as np\n"
                    "from dcbrl._jit.cache import claim\n"
                    "from dcbrl.learners import tabular\n"
                    "k = tabular.row_max\n"
                    "sig = tuple(k.typeof_pyval(a) for a in (np.zeros((1, 2, 4), np.float32),"
                    " 0, 1))\n"
                    "print(claim(k._cache.claim_path(sig), wait=False), flush=True)\n"
                    "sys.stdin.readline()\n", **env)
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "True"
        assert _python(code.replace("(1, 2, 4))", "(1, 2, 4), np.float32)"), PACKAGE.parent,
                       **env) == "0"
    finally:
        holder.kill()
        holder.wait()


def test_a_failing_helper_costs_the_compile_nothing(tmp_path: Path) -> None:
    """A helper whose calls fail (here a kernel listed with arguments it cannot take) ends
    without holding anything: the caller's own compile runs as without it, same result."""
    code = ("import numpy as np\n"
            "from dcbrl._jit import ensure_compiled\n"
            "from dcbrl.learners import tabular\n"
            "q = np.zeros((1, 2, 4)); q[0, 1, 2] = 3.0\n"
            "bad = [(tabular.row_max, ('not', 'a', 'table', 'at all'))]\n"
            "seconds = ensure_compiled(tabular.row_max, (q, 0, 1), aside=lambda: bad)\n"
            "print(seconds > 0, tabular.row_max(q, 0, 1))\n")
    assert _python(code, PACKAGE.parent, DCBRL_CACHE_DIR=str(tmp_path)) == "True 3.0"
