"""Results pinned: the records and final learner state of fixed runs equal `golden_records.npz`.

The file was made by `tests/data/make_golden.py` before the speed work; any change of the
numbers (a rule, the random streams, the order of draws) fails here. Regenerate it only for an
intended change of a rule, and say so in the commit.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

DATA = Path(__file__).parent.parent / "data"


def _load(path: Path) -> ModuleType:
    """Import tests/data/make_golden.py by its path (tests/data is not a package)."""
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


make_golden = _load(DATA / "make_golden.py")
GOLDEN = np.load(DATA / "golden_records.npz", allow_pickle=False)


@pytest.mark.parametrize("case", make_golden.cases(), ids=lambda c: make_golden.key(*c))
def test_records_and_state_match_the_golden_file(case: tuple[str, str, str, dict[str, object]]
                                                 ) -> None:
    k = make_golden.key(*case)
    for name, arr in make_golden.compute(*case).items():
        np.testing.assert_array_equal(arr, GOLDEN[f"{k}/{name}"], err_msg=f"{k}/{name}")


OLD = np.load(DATA / "golden_records_v1.npz", allow_pickle=False)


@pytest.mark.parametrize("case", make_golden.old_rule_cases(), ids=lambda c: make_golden.key(*c))
def test_the_old_rules_as_options_give_the_records_made_before_them(
        case: tuple[str, str, str, dict[str, object]]) -> None:
    """share_scope = "all" and merge_shared = "always" are the rules before SPEC 2's scope and
    SPEC 4 step 7's on-success merge: with them the records and state are the old file's."""
    sc, ch, alg, params = case
    k = make_golden.key(*case)
    old = {**params, **make_golden.OLD_RULES[alg]}
    for name, arr in make_golden.compute(sc, ch, alg, old).items():
        np.testing.assert_array_equal(arr, OLD[f"{k}/{name}"], err_msg=f"{k}/{name} (old rules)")
