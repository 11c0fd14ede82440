"""Every JSON Schema in schemas/ is a valid Draft 2020-12 schema, and the documents they
describe validate (or fail) as they should."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import jsonschema
import pytest

from pipeline.io.session import SCHEMA_DIR, load_schema, schema_errors

SCHEMAS = sorted(SCHEMA_DIR.rglob("*.json"))


def test_schema_folder_has_the_documented_schemas():
    names = {p.name for p in SCHEMAS}
    assert {"session.schema.json", "manifest_row.schema.json", "archive.schema.json",
            "plate_csv.schema.json"} <= names
    assert (SCHEMA_DIR / "plate_csv.md").is_file()


@pytest.mark.parametrize("path", SCHEMAS, ids=lambda p: str(p.relative_to(SCHEMA_DIR)))
def test_is_valid_draft_2020_12(path: Path):
    schema = json.loads(path.read_text(encoding="utf-8"))
    cls = jsonschema.validators.validator_for(schema, default=jsonschema.Draft202012Validator)
    assert cls is jsonschema.Draft202012Validator, f"{path.name} declares {schema.get('$schema')}"
    cls.check_schema(schema)


def test_check_schema_rejects_a_broken_schema():
    with pytest.raises(jsonschema.SchemaError):
        jsonschema.Draft202012Validator.check_schema({"type": "nonsense"})


def test_sample_session_toml_validates(sample_session):
    data = tomllib.loads((sample_session / "session.toml").read_text())
    assert schema_errors(data, load_schema("session.schema.json")) == []


def test_manifest_row_schema():
    schema = load_schema("manifest_row.schema.json")
    ok = {"trial_id": "T02_01", "test": "T02", "drop_height_m": 0.5, "c3d": "a.c3d",
          "operator": "EA"}
    assert schema_errors(ok, schema) == []
    pair = {"trial_id": "x", "test": "T01", "drop_height_m": 0.3, "plate_csv": "p.csv",
            "mocap_csv": "m.csv"}
    assert schema_errors(pair, schema) == []
    both = dict(ok, plate_csv="p.csv")
    assert schema_errors(both, schema)[0][0] == "c3d"
    errs = dict(schema_errors({"trial_id": "x"}, schema))
    assert errs["drop_height_m"] == "required 'drop_height_m' is missing"
    assert errs["test"] == "required 'test' is missing" and "c3d" in errs
