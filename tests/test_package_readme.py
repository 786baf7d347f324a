"""The generated package's README as rendered for every golden's spec and a design with one
frequency and no S3 column (tests/data/halfspace.toml), in both precisions: nothing left unfilled,
no Python reprs, no arithmetic left to the reader."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

import generator
from conftest import EXAMPLES
from generator.codegen import package as codegen

DATA = Path(__file__).resolve().parent / "data"
SPECS = {"rigid_body": EXAMPLES / "rigid_body.toml", "rolling_disc": EXAMPLES / "rolling_disc.toml",
         "chained_form": EXAMPLES / "chained_form.toml", "halfspace": DATA / "halfspace.toml"}
#: text no README should hold: template syntax, the API table's {p}, Python's reprs of empty or
#: nested lists and of None, a division by one, a sentence ending in a bare number
NONSENSE = {
    "template syntax": r"\{\{|\}\}|\{%|%\}|\{#",
    "unexpanded {p}": r"\{p\}|\{P\}",
    "None": r"\bNone\b",
    "a Python list": r"= \[",
    "a division by 1": r"/ 1\b(?!\.\d)",
    "nan or inf": r"\b(nan|inf)\b",
    "a sentence ending in a bare integer": r"[/*] \d+\.\s*$",
}


@pytest.fixture(scope="module", params=sorted(SPECS))
def design(request):
    return generator.design(generator.load_spec(SPECS[request.param]))


@pytest.mark.parametrize("precision", ["double", "float"])
def test_readme_has_no_unfilled_or_nonsense_text(design, precision):
    text = codegen.render(design, precision)["README.md"]
    for what, pattern in NONSENSE.items():
        for number, line in enumerate(text.splitlines(), 1):
            assert not re.search(pattern, line), f"{design.name} README.md:{number}: {what}: {line}"


def test_readme_states_the_shortest_period_as_a_number(design):
    """The actuator advice names the shortest period of the controls, eps / K_max, in seconds."""
    text = codegen.render(design, "double")["README.md"]
    ks = [*design.columns.K2, *(k for pair in design.columns.K3 for k in (*pair, sum(pair)))]
    period = design.epsilon / max(ks)
    assert f"{period:.3g} s" in text, (design.name, period)


def test_readme_documents_the_closed_tau_interval(design):
    text = " ".join(codegen.render(design, "double")["README.md"].split())
    assert "[0, eps]" in text and "[0, eps)" not in text
