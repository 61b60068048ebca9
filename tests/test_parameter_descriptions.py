"""The per-replica parameters' descriptions against docs/model.md's parameter table.

A field's ``description`` in the config schema is the one text of what it means: the
configuration table, the HDF5 ``description`` attributes of the replica table and the
docs read it. Here every per-replica control parameter's description is held to the row
of docs/model.md §3.1 (the parameter table) for its config key:

- the row exists (a new per-replica parameter needs its row);
- the description contains the row's meaning up to its first ";" (the quantity named);
- it names no term of Eq. (1) that the row's meaning does not name (a description of the
  capacity of L_i that speaks of attraction contradicts the table);
- its units agree with the table's units paragraph (dimensionless, or ``[unit]``);
- the row's symbol and default are the schema's.

The wrong words the HDF5 files used to carry must fail these checks, and do (below).
"""
from __future__ import annotations

import io
import re
from fractions import Fraction
from pathlib import Path

import pytest
from pydantic import BaseModel

from taichi_school.config.ensemble import control_parameters
from taichi_school.config.reference import config_table
from taichi_school.config.schema import ModelConfig, RunConfig

MODEL_MD = Path(__file__).resolve().parents[1] / "docs" / "model.md"
CONTROL = control_parameters(ModelConfig)

#: The terms of Eq. (1), each by the stems that name it in words.
TERMS = {
    "self-propulsion": ("self-propul", "preferred speed"),
    "alignment": ("align",),
    "repulsion": ("repul", "repel"),
    "attraction": ("attract",),
    "gravity": ("gravit",),
}


def _cells(line: str) -> list[str]:
    """The cells of a Markdown table row (a "|" inside backticks does not split)."""
    cells, cell, code = [], "", False
    for ch in line.strip().strip("|"):
        if ch == "`":
            code = not code
        if ch == "|" and not code:
            cells.append(cell.strip())
            cell = ""
        else:
            cell += ch
    return cells + [cell.strip()]


def _plain(text: str) -> str:
    return " ".join(text.replace("`", "").split()).lower()


def parameter_section() -> str:
    """The text of docs/model.md §3.1, from its heading to the next heading."""
    text = MODEL_MD.read_text(encoding="utf-8")
    start = text.index("### 3.1 Parameters")
    end = text.index("\n#", start + 1)
    return text[start:end]


def parameter_rows() -> dict[str, dict]:
    """The parameter table of docs/model.md by config key (``model.N_u``): symbol, default,
    meaning (markup as written)."""
    lines = parameter_section().splitlines()
    head = next(i for i, line in enumerate(lines) if _cells(line)[:4] == ["symbol", "config key", "default",
                                                                          "meaning"])
    rows = {}
    for line in lines[head + 2:]:
        if not line.startswith("|"):
            break
        symbol, key, default, meaning = _cells(line)[:4]
        rows[key.strip("`")] = {"symbol": symbol.strip("`"), "default": default, "meaning": meaning}
    return rows


def dimensionless_symbols() -> set[str]:
    """The symbols the units paragraph of §3.1 calls dimensionless."""
    found = re.search(r"([^.;]*) (?:is|are) dimensionless", parameter_section())
    return set(re.findall(r"`([^`]+)`", found.group(1))) if found else set()


def terms_named(text: str) -> set[str]:
    text = _plain(text)
    return {term for term, stems in TERMS.items() if any(stem in text for stem in stems)}


def problems(key: str, description: str, row: dict | None, dimensionless: set[str]) -> list[str]:
    """What is wrong with the ``description`` of the control parameter ``key`` against its
    ``row`` of the parameter table (empty when it agrees)."""
    if row is None:
        return [f"docs/model.md's parameter table has no row for model.{key}"]
    out = []
    quantity = _plain(row["meaning"].split(";")[0])
    if quantity not in _plain(description):
        out.append(f"model.{key}: the description does not name the table's quantity {quantity!r}")
    extra = terms_named(description) - terms_named(row["meaning"])
    if extra:
        out.append(f"model.{key}: the description names terms of Eq. (1) the table's meaning does not: "
                   f"{sorted(extra)}")
    if key in dimensionless and "dimensionless" not in description:
        out.append(f"model.{key}: docs/model.md calls it dimensionless, the description does not")
    if key not in dimensionless and not re.search(r"\[[^\]]+\]\s*$", description):
        out.append(f"model.{key}: the description does not end with its units [...]")
    return out


def test_the_table_is_found_and_holds_every_per_replica_parameter():
    rows = parameter_rows()
    assert {"model.N", "model.r_e", "integrator.dt"} <= set(rows)
    assert [p.key for p in CONTROL] == ["N_u", "lambda", "zeta"]
    for p in CONTROL:
        assert f"model.{p.key}" in rows, f"docs/model.md §3.1 has no row for model.{p.key}"
        row = rows[f"model.{p.key}"]
        assert row["symbol"] == p.key
        assert float(Fraction(row["default"])) == pytest.approx(p.default), (p.key, row["default"], p.default)
    assert {p.key for p in CONTROL} <= dimensionless_symbols()


@pytest.mark.parametrize("p", CONTROL, ids=lambda p: p.key)
def test_every_per_replica_description_agrees_with_docs_model(p):
    assert p.description == ModelConfig.model_fields[p.attr].description
    assert p.description, f"model.{p.key} has no description in the config schema"
    assert problems(p.key, p.description, parameter_rows().get(f"model.{p.key}"), dimensionless_symbols()) == []


@pytest.mark.parametrize("key, wrong", [
    ("N_u", "number of nearest neighbours an agent is attracted to (model.N_u)"),
    ("lambda", "strength lambda of the attraction (model.lambda)"),
    ("zeta", "strength zeta of the alignment (model.zeta)"),
    ("zeta", "gravity (vertical damping): the strength of the alignment (dimensionless)"),
    ("N_u", "interaction capacity, the most neighbours in L_i, the nearest agents within r_e that agent i "
            "aligns with and is repelled by [r_e]"),
])
def test_wrong_descriptions_fail_the_check(key, wrong):
    rows = parameter_rows()
    assert problems(key, wrong, rows[f"model.{key}"], dimensionless_symbols())
    assert problems(key, wrong, None, set())


def test_every_schema_field_has_a_description():
    def walk(section, prefix):
        for name, field in section.model_fields.items():
            yield prefix + (field.alias or name), field
            if isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel):
                yield from walk(field.annotation, prefix + (field.alias or name) + ".")
    missing = [key for key, field in walk(RunConfig, "") if not field.description]
    assert missing == []


def test_the_hdf5_attributes_and_the_config_table_carry_the_schema_descriptions():
    h5py = pytest.importorskip("h5py")
    from taichi_school.writers.h5 import write_replica_table
    cfg = RunConfig.model_validate({"model": {"N": 20, "zeta": [0.0, 1.0]}, "box": {"L": [10, 10, 10]},
                                    "initial": {"radius": 2.0}, "ensemble": {"replicas": 2}})
    with h5py.File(io.BytesIO(), "w") as f:
        write_replica_table(f, cfg)
        for p in CONTROL:
            for ds in (f[p.key], f["replicas"][p.key]):
                assert ds.attrs["description"] == f"{p.description} (model.{p.key})"
                assert ds.attrs["units"] == "1"
    table = config_table()
    for p in CONTROL:
        row = next(line for line in table.splitlines() if line.startswith(f"| `model.{p.key}` |"))
        assert row.endswith(f"| {p.description}; or a list, one per replica |"), row
