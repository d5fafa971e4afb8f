"""The compiled loop's own structures (its behaviour: test_golden, test_train_threads)."""

from __future__ import annotations

from dataclasses import fields

from dcbrl.experiments.loop import EvalRecs, Records
from dcbrl.experiments.records import EpisodeRecords, EvalRecords


def test_the_kernels_records_name_every_stored_column() -> None:
    """`train` fills a world's `Records` / `EvalRecs` from the columns of the same names:
    a column added to `EpisodeRecords` or `EvalRecords` alone would never be written."""
    assert set(Records._fields) == {f.name for f in fields(EpisodeRecords)}
    assert set(EvalRecs._fields) == {f.name for f in fields(EvalRecords)}
