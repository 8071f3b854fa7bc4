"""mavio.params: the parameter table both programs use (autopilot.params, sitl.params)."""
import os
import stat

import numpy as np
import pytest

from mavio.files import write_text_atomic
from mavio.params import ParamDef, ParamError, ParamFileError, ParamTable, to_float32

DEFS = (ParamDef("A_GAIN", 0.5, 0.001, 2.0, "a gain"), ParamDef("A_MODE", 1, 0, 3, "a switch", True),
        ParamDef("A_MIN", 0.0, 0.0, 1.0, "below A_MAX"), ParamDef("A_MAX", 1.0, 0.0, 1.0, "above A_MIN"))


class Ordered(ParamTable):
    def check_consistent(self, changed):
        if self["A_MIN"] >= self["A_MAX"]:
            raise ValueError("A_MIN must stay below A_MAX")


def test_values_are_real32_and_refusals_keep_the_old_value():
    t = Ordered(DEFS, aliases={"PX4_GAIN": "A_GAIN"})
    heard = []
    t.on_change(lambda name, value: heard.append((name, value)))
    assert t["A_GAIN"] == to_float32(0.5) and t["PX4_GAIN"] == t["A_GAIN"] and "PX4_GAIN" in t
    assert t.set("A_GAIN", 0.1) == to_float32(0.1) != 0.1
    assert t.set("A_GAIN", to_float32(0.001)) == to_float32(0.001)      # a bound that went through REAL32
    assert t.set("A_GAIN", np.float32(1.5)) == 1.5                        # numpy's scalars are numbers too
    for value, why in [(float("nan"), "not a finite number"), (float("inf"), "not a finite number"),
                       (2.5, "outside its range"), (1e300, "outside its range"), ("1.0", "not a number"),
                       (True, "not a number")]:
        with pytest.raises(ParamError, match=why):
            t.set("A_GAIN", value)
    with pytest.raises(ParamError, match="whole number"):
        t.set("A_MODE", 1.5)
    with pytest.raises(ParamError, match="unknown"):
        t.set("A_NOPE", 1.0)
    with pytest.raises(ParamError, match="A_MIN must stay below A_MAX"):
        t.set("A_MIN", 1.0)
    assert t["A_GAIN"] == 1.5 and t["A_MIN"] == 0.0 and t.version == 3
    assert heard == [("A_GAIN", to_float32(0.1)), ("A_GAIN", to_float32(0.001)), ("A_GAIN", 1.5)]


def test_a_file_is_checked_whole_and_saved_atomically(tmp_path):
    t = ParamTable(DEFS)
    bad = tmp_path / "bad.parm"
    bad.write_text("A_GAIN 1.0\nA_MODE 1e300\n")          # beyond float32: a clear refusal, no OverflowError
    with pytest.raises(ParamFileError, match=r"bad.parm:2: A_MODE: 1e\+300 is outside its range"):
        t.load_file(str(bad))
    assert t["A_GAIN"] == to_float32(0.5)                  # nothing applied
    good = tmp_path / "good.parm"
    good.write_text("# comment\nA_GAIN, 1.25\nA_MODE 2\n")
    assert t.load_file(str(good)) == 2
    saved = tmp_path / "saved.parm"
    t.save_file(str(saved))
    again = ParamTable(DEFS)
    assert again.load_file(str(saved)) == len(DEFS) and dict(again.items()) == dict(t.items())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.parm", "good.parm", "saved.parm"]   # no temp file left


def test_write_text_atomic_keeps_the_old_file_when_writing_fails(tmp_path):
    path = tmp_path / "key"
    write_text_atomic(str(path), "old\n", mode=0o600)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    with pytest.raises(UnicodeEncodeError):
        write_text_atomic(str(path), "new \u00e9\n", encoding="ascii")
    assert path.read_text() == "old\n" and os.listdir(tmp_path) == ["key"]
