"""Parameter table: names, ranges, NaN, aliases, the file format, atomic save."""
import math
import os

import pytest

from autopilot.control.types import ControlParams
from autopilot.estimation.types import EkfParams
from autopilot.params import (ALIASES, DERIVED_CONTROL, PROFILE_DEFAULTS, ParamError, ParamFileError, ParamTable,
                              ekf_param_name, markdown_table, to_float32)
from dataclasses import fields


def test_every_parameter_is_named_ranged_documented_and_defaults_in_range():
    t = ParamTable()
    names = [d.name for d in t.defs]
    assert len(names) == len(set(names))
    for d in t.defs:
        assert 1 <= len(d.name) <= 16, d.name
        assert d.doc and "\n" not in d.doc
        assert d.lo <= d.default <= d.hi, d.name
        assert t[d.name] == to_float32(d.default)


def test_table_covers_the_estimator_and_control_dataclasses():
    t = ParamTable()
    for f in fields(EkfParams):
        assert ekf_param_name(f.name) in t
    for f in fields(ControlParams):
        assert (f.name in t) != (f.name in DERIVED_CONTROL)
    for name in ("FS_TGT_TMO", "FS_TGT_LAND_T", "TKO_HEIGHT", "TRK_FRENET", "CA_FRAME", "CAM_WIDTH",
                 "CAM_HEIGHT", "CAM_HFOV", "TGT_LENGTH", "SR_ATTITUDE", "FS_GCS_ENABLE"):
        assert name in t
    assert t["FS_GCS_ENABLE"] == 0.0          # off by default


def test_objects_built_from_the_table_follow_it():
    t = ParamTable()
    t.set("EKF_RNG_N", 0.05)
    t.set("MPC_XY_P", 2.5)
    t.set("CAM_WIDTH", 640)
    assert t.ekf_params().range_noise == pytest.approx(0.05)
    c = t.control_params()
    assert c.MPC_XY_P == 2.5
    assert c.TRK_FOCAL_PX == pytest.approx(320.0, rel=1e-6)    # 640 px, 90 deg
    t.set("TGT_LENGTH", 0.3)
    assert t.control_params().TRK_TGT_LEN == pytest.approx(0.3)


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf, 100.0, 0.0, "1.0", True])
def test_bad_values_are_refused_and_the_old_value_stays(value):
    t = ParamTable()
    old = t["TKO_HEIGHT"]
    with pytest.raises(ParamError) as e:
        t.set("TKO_HEIGHT", value)
    assert "TKO_HEIGHT" in str(e.value)
    assert t["TKO_HEIGHT"] == old


def test_integer_parameters_and_cross_field_rules():
    t = ParamTable()
    with pytest.raises(ParamError, match="whole number"):
        t.set("CA_FRAME", 0.5)
    t.set("CA_FRAME", 1)
    assert t["CA_FRAME"] == 1.0
    t.set("MPC_THR_MIN", 0.3)
    with pytest.raises(ParamError, match="MPC_THR_MAX"):
        t.set("MPC_THR_MAX", 0.2)          # in its own range, but below MPC_THR_MIN
    assert t["MPC_THR_MAX"] == 1.0


def test_boundary_values_survive_float32():
    t = ParamTable()
    d = t.definition("MPC_TILTMAX_AIR")
    t.set(d.name, to_float32(d.hi))          # what a GCS sends back after reading REAL32
    t.control_params()                       # still valid for the dataclass


def test_px4_alias_reads_and_writes_our_parameter():
    t = ParamTable()
    assert ALIASES["MIS_TAKEOFF_ALT"] == "TKO_HEIGHT"
    assert "MIS_TAKEOFF_ALT" in t
    t.set("MIS_TAKEOFF_ALT", 1.5)
    assert t["TKO_HEIGHT"] == 1.5 and t.get("MIS_TAKEOFF_ALT") == 1.5
    assert t.index("MIS_TAKEOFF_ALT") == t.index("TKO_HEIGHT")
    assert "MIS_TAKEOFF_ALT" not in [d.name for d in t.defs]     # not listed twice


def test_listeners_hear_accepted_changes_only():
    t = ParamTable()
    seen = []
    t.on_change(lambda n, v: seen.append((n, v)))
    t.set("FS_TGT_TMO", 2.0)
    with pytest.raises(ParamError):
        t.set("FS_TGT_TMO", -1.0)
    t.set("FS_TGT_TMO", 2.0)                  # unchanged: no event
    assert seen == [("FS_TGT_TMO", 2.0)]


def test_file_round_trip_mavproxy_format(tmp_path):
    t = ParamTable()
    t.set("TKO_HEIGHT", 1.25)
    t.set("EKF_C_MIN_T", 7.0)
    path = tmp_path / "ap.parm"
    t.save_file(str(path))
    text = path.read_text()
    assert text.startswith("#") and "TKO_HEIGHT" in text
    u = ParamTable()
    assert u.load_file(str(path)) == len(u)
    assert list(u.items()) == list(t.items())


def test_file_accepts_comments_commas_and_aliases(tmp_path):
    path = tmp_path / "p.txt"
    path.write_text("# comment\n\nTKO_HEIGHT 1.5  # trailing\nFS_TGT_TMO,2\nMIS_TAKEOFF_ALT\t1.75\n")
    t = ParamTable()
    assert t.load_file(str(path)) == 3
    assert t["TKO_HEIGHT"] == 1.75 and t["FS_TGT_TMO"] == 2.0


@pytest.mark.parametrize("content,line,word", [
    ("TKO_HEIGHT 1.0\nNOPE_PARAM 3\n", 2, "unknown parameter"),
    ("TKO_HEIGHT abc\n", 1, "not a number"),
    ("TKO_HEIGHT 1.0 2.0\n", 1, "expected 'NAME VALUE'"),
    ("# ok\nTKO_HEIGHT 99\n", 2, "outside its range"),
    ("TKO_HEIGHT nan\n", 1, "not a finite number"),
])
def test_corrupt_file_is_a_clear_error_naming_file_and_line_and_applies_nothing(tmp_path, content, line, word):
    path = tmp_path / "bad.parm"
    path.write_text("FS_TGT_TMO 3\n" + content)
    t = ParamTable()
    with pytest.raises(ParamFileError) as e:
        t.load_file(str(path))
    msg = str(e.value)
    assert f"{path}:{line + 1}:" in msg and word in msg
    assert t["FS_TGT_TMO"] == 1.0           # nothing applied


def test_binary_or_missing_file_is_a_clear_error(tmp_path):
    path = tmp_path / "bin.parm"
    path.write_bytes(b"\xff\xfe\x00garbage\x81")
    with pytest.raises(ParamFileError, match="bin.parm"):
        ParamTable().load_file(str(path))
    with pytest.raises(ParamFileError, match="cannot read"):
        ParamTable().load_file(str(tmp_path / "missing.parm"))


def test_atomic_save_interrupted_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "ap.parm"
    old = ParamTable()
    old.save_file(str(path))
    before = path.read_bytes()
    new = ParamTable()
    new.set("TKO_HEIGHT", 2.0)

    real_fsync = os.fsync

    def crash(fd):          # the machine "dies" after the data was written, before the rename
        raise KeyboardInterrupt("power cut")

    monkeypatch.setattr(os, "fsync", crash)
    with pytest.raises(KeyboardInterrupt):
        new.save_file(str(path))
    monkeypatch.setattr(os, "fsync", real_fsync)
    assert path.read_bytes() == before                       # the old file, intact
    assert [p.name for p in tmp_path.iterdir()] == ["ap.parm"]   # no temporary left behind
    check = ParamTable()
    check.load_file(str(path))
    assert check["TKO_HEIGHT"] == 1.0

    def crash_replace(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", crash_replace)
    with pytest.raises(OSError):
        new.save_file(str(path))
    monkeypatch.undo()
    assert path.read_bytes() == before
    new.save_file(str(path))                                 # and then the new one, whole
    check = ParamTable()
    check.load_file(str(path))
    assert check["TKO_HEIGHT"] == 2.0


def test_markdown_table_lists_every_parameter():
    t = ParamTable()
    md = markdown_table(t)
    for d in t.defs:
        assert f"`{d.name}`" in md


def test_docs_parameter_table_is_generated_from_the_code():
    from pathlib import Path

    from autopilot.params import DOC_BEGIN, DOC_END

    doc = (Path(__file__).resolve().parents[2] / "docs" / "autopilot.md").read_text()
    generated = doc.split(DOC_BEGIN, 1)[1].split(DOC_END, 1)[0].strip()
    assert generated == markdown_table().strip(), "run: python -m autopilot.params --doc docs/autopilot.md"


def test_the_hardware_profile_starts_from_its_own_outer_gains_and_resets_to_them(tmp_path):
    sitl, hw = ParamTable(), ParamTable(profile="hardware")
    assert PROFILE_DEFAULTS["hardware"] == {"MPC_XY_P": 1.8, "MPC_XY_VEL_P": 4.0}
    assert sitl["MPC_XY_P"] == 3.0 and sitl["MPC_XY_VEL_P"] == 6.0            # the sweep's lockstep tuning
    assert hw["MPC_XY_P"] == to_float32(1.8) and hw["MPC_XY_VEL_P"] == 4.0
    assert hw.control_params().MPC_XY_VEL_P == 4.0                           # what the cascade is built from
    others = [d.name for d in sitl.defs if d.name not in PROFILE_DEFAULTS["hardware"]]
    assert all(hw[n] == sitl[n] for n in others)
    f = tmp_path / "hw.parm"
    f.write_text("MPC_XY_P 2.5\n")
    hw.load_file(str(f))                                                     # a file still sets it
    assert hw["MPC_XY_P"] == 2.5
    hw.reset_defaults()                                                      # PARAM reset: the profile's
    assert hw["MPC_XY_P"] == to_float32(1.8)
    with pytest.raises(ValueError, match="profile"):
        ParamTable(profile="px4")
