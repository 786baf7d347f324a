"""generator.symbolic.columns: the index sets and frequencies as one value, in F's column order."""
from __future__ import annotations

import dataclasses
import subprocess
import sys
from pathlib import Path

import pytest

import generator
from generator.symbolic.columns import Columns, Entry, index_sets

ROOT = Path(__file__).resolve().parents[1]
DISC = Columns.of(2, [1, 2], [[1, 2]], [[1, 2, 2]], [1], [[3, 7]])


def test_iterates_in_the_column_order_of_F() -> None:
    assert list(DISC) == [Entry("S1", (1,), (), 0), Entry("S1", (2,), (), 1),
                          Entry("S2", (1, 2), (1,), 2), Entry("S3", (1, 2, 2), (3, 7), 3)]
    assert len(DISC) == 4
    assert DISC.inputs == ((1,), (2,), (1, 2), (1, 2, 2)) == index_sets((1, 2), [(1, 2)],
                                                                        [(1, 2, 2)])
    assert [e.label for e in DISC] == ["f1", "f2", "[f1, f2]", "[[f1, f2], f2]"]


def test_plain_tuples_and_json() -> None:
    assert DISC == Columns(2, (1, 2), ((1, 2),), ((1, 2, 2),), (1,), ((3, 7),))
    assert DISC.to_json() == {"S1": [1, 2], "S2": [[1, 2]], "S3": [[1, 2, 2]],
                              "frequencies": {"S2": [1], "S3": [[3, 7]]}}
    with pytest.raises(dataclasses.FrozenInstanceError):
        DISC.S1 = (1,)  # type: ignore[misc]


def test_one_frequency_per_entry() -> None:
    with pytest.raises(ValueError, match="one frequency"):
        Columns.of(2, [1, 2], [[1, 2]], [], [1, 2], [])
    with pytest.raises(ValueError, match="one frequency"):
        Columns.of(2, [1, 2], [], [[1, 2, 1]], [], [])


def test_import_does_not_load_casadi() -> None:
    code = "import generator.symbolic.columns, sys; print('casadi' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True)
    assert out.stdout.strip() == "False"


def test_chosen_sets_live_in_the_design_not_in_the_spec() -> None:
    """chained_form leaves [brackets] out; its comment names F = (f1, f2, [f1, f2],
    [[f1, f2], f1])."""
    spec = generator.load_spec(ROOT / "examples" / "chained_form.toml")
    d = generator.design(spec)
    assert d.spec is spec and (spec.S1, spec.S2, spec.S3) == ((), (), ())
    assert d.columns.inputs == ((1,), (2,), (1, 2), (1, 2, 1))
    assert d.resonance.ok
