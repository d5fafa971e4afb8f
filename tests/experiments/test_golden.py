"""Results pinned: the records and final learner state of fixed runs equal `golden_records.npz`.

The file was made by `tests/data/make_golden.py` before the speed work; any change of the
numbers (a rule, the random streams, the order of draws) fails here. Regenerate it only for an
intended change of a rule, and say so in the commit.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).parent.parent / "data"
sys.path.insert(0, str(DATA))
import make_golden  # noqa: E402

GOLDEN = np.load(DATA / "golden_records.npz", allow_pickle=False)


@pytest.mark.parametrize("case", make_golden.cases(), ids=lambda c: make_golden.key(*c))
def test_records_and_state_match_the_golden_file(case: tuple[str, str, str, dict[str, object]]
                                                 ) -> None:
    k = make_golden.key(*case)
    for name, arr in make_golden.compute(*case).items():
        np.testing.assert_array_equal(arr, GOLDEN[f"{k}/{name}"], err_msg=f"{k}/{name}")
