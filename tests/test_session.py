"""session.toml and manifest.csv validation: messages name file, row/trial and field."""

from __future__ import annotations

import pytest

from c3d_factory import SESSION_TOML, make_session
from pipeline.errors import InputError
from pipeline.io.session import load_session, load_session_toml


@pytest.fixture()
def root(tmp_path):
    return make_session(tmp_path / "s")


def _toml(root, text):
    (root / "session.toml").write_text(text)
    return root / "session.toml"


def test_valid_session(root):
    sess = load_session(root)
    assert sess.name == "factory session"
    assert [r.trial_id for r in sess.rows] == ["T02_000", "T02_001", "T02_002"]
    assert all(r.error is None for r in sess.rows)
    r = sess.rows[0]
    assert r.values["drop_height_m"] == 0.5 and r.raw["note"] == "ok"
    assert r.paths["c3d"] == (root / "trials" / "T02_000.c3d").resolve()
    assert r.line == 2


def test_sample_session_is_valid(sample_session):
    sess = load_session(sample_session)
    assert len(sess.rows) > 0 and all(r.error is None for r in sess.rows)


@pytest.mark.parametrize("bad,pattern", [
    ("[plate]\nnatural_frequncy_hz = 1", r"field plate.natural_frequncy_hz: unknown key "
     r"'natural_frequncy_hz' \(did you mean 'natural_frequency_hz'\?\)"),
    ("[dumy]\nmass_kg = 1", r"field dumy: unknown table 'dumy' \(did you mean 'dummy'\?\)"),
    ("[plate]\nvertical_axis = \"up\"", r"field plate.vertical_axis: 'up' is not one of"),
])
def test_unknown_or_bad_keys(root, bad, pattern):
    text = SESSION_TOML.format(plate_extra="")
    if bad.startswith("[plate]"):
        text = text.replace("top_mass_kg = 15.0", "top_mass_kg = 15.0\n" + bad.split("\n")[1])
    else:
        text += "\n" + bad + "\n"
    path = _toml(root, text)
    with pytest.raises(InputError, match=r"session.toml.*" + pattern):
        load_session_toml(path)


def test_wrong_type_and_missing_required(root):
    text = SESSION_TOML.format(plate_extra="").replace("mass_kg = 0.35", 'mass_kg = "light"')
    with pytest.raises(InputError, match=r"field dummy.mass_kg: 'light' is not of type "
                       "'number'"):
        load_session_toml(_toml(root, text))
    text = SESSION_TOML.format(plate_extra="").replace("damping_ratio = 0.01\n", "")
    with pytest.raises(InputError, match=r"field plate.damping_ratio: required 'damping_ratio' "
                       "is missing"):
        load_session_toml(_toml(root, text))
    with pytest.raises(InputError, match=r"session.toml: not valid TOML"):
        load_session_toml(_toml(root, "[plate\n"))


def test_manifest_missing_column_suggests(root):
    (root / "manifest.csv").write_text("trial_id,test,drop_hieght_m,c3d\nA,T02,0.5,x.c3d\n")
    with pytest.raises(InputError, match=r"manifest.csv, field drop_height_m: required column "
                       r"'drop_height_m' is missing \(did you mean 'drop_hieght_m'\?\)"):
        load_session(root)


def test_manifest_row_errors_name_row_trial_and_field(root):
    (root / "manifest.csv").write_text(
        "trial_id,test,drop_height_m,c3d,plate_csv\n"
        "A,T02,-0.5,trials/T02_000.c3d,\n"             # line 2: height not positive
        "B/1,T02,0.5,trials/T02_001.c3d,\n"            # line 3: id not a group name
        "C,T02,0.5,trials/T02_002.c3d,trials/p.csv\n"  # line 4: both kinds of file
        "D,T02,0.5,/etc/hosts,\n"                      # line 5: absolute path outside
        "E,T02,0.5,,\n")                               # line 6: no file at all
    rows = load_session(root).rows
    msgs = {r.line: str(r.error) for r in rows}
    assert "trial A, field drop_height_m: row 2: -0.5 is less than or equal to the minimum" \
        in msgs[2]
    assert "trial B/1, field trial_id: row 3: 'B/1' does not match" in msgs[3]
    # row 4 has two problems, and both are listed
    assert "trial C: row 4: 2 problems: (1) field c3d: give either c3d, or plate_csv" in msgs[4]
    assert "(2) field plate_csv: file 'trials/p.csv' not found in the session folder" in msgs[4]
    assert "trial D, field c3d: row 5: path '/etc/hosts' escapes the session folder" in msgs[5]
    assert "trial E, field c3d: row 6: give either c3d, or plate_csv" in msgs[6]


def test_symlink_out_of_the_session_escapes(root, tmp_path):
    outside = tmp_path / "elsewhere.c3d"
    outside.write_bytes((root / "trials" / "T02_000.c3d").read_bytes())
    (root / "trials" / "link.c3d").symlink_to(outside)
    (root / "manifest.csv").write_text("trial_id,test,drop_height_m,c3d\n"
                                       "L,T02,0.5,trials/link.c3d\n")
    row = load_session(root).rows[0]
    with pytest.raises(InputError, match="trial L, field c3d: row 2: path 'trials/link.c3d' "
                       "escapes the session folder"):
        raise row.error


def test_extra_cells_and_duplicate_columns(root):
    (root / "manifest.csv").write_text("trial_id,test,drop_height_m,c3d\n"
                                       "A,T02,0.5,trials/T02_000.c3d,surplus\n")
    with pytest.raises(InputError, match=r"trial A, field column 5: row 2: row has 1 cell.s. "
                       r"more than the header \(4 columns\)"):
        raise load_session(root).rows[0].error
    (root / "manifest.csv").write_text("trial_id,test,test,drop_height_m,c3d\n"
                                       "A,T02,T02,0.5,trials/T02_000.c3d\n")
    with pytest.raises(InputError, match=r"field test: column\(s\) 'test' \(columns 2, 3\) "
                       "appear twice"):
        load_session(root)


def test_declared_rates(root):
    text = SESSION_TOML.format(plate_extra="rate_hz = 1000.0") + "\n[mocap]\nrate_hz = 100.0\n"
    _toml(root, text)
    (root / "manifest.csv").write_text("trial_id,test,drop_height_m,c3d,plate_rate_hz\n"
                                       "A,T02,0.5,trials/T02_000.c3d,2000\n"
                                       "B,T02,0.5,trials/T02_001.c3d,\n")
    sess = load_session(root)
    a, b = sess.rows
    assert sess.declared_rate("plate", a) == (2000.0, "manifest.csv column plate_rate_hz")
    assert sess.declared_rate("plate", b) == (1000.0, "session.toml [plate] rate_hz")
    assert sess.declared_rate("mocap", b) == (100.0, "session.toml [mocap] rate_hz")
