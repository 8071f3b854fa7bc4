import pytest

from mavio.link import mavlink
from sitl.params import PARAM_TABLE, ParamError, ParamServer, SimParams, param_table_markdown, real32

from tests.helpers import Wire, arrived

REQUIRED = ["SIM_WIND_N", "SIM_WIND_E", "SIM_WIND_D", "SIM_GUST", "SIM_NOISE_SCALE", "SIM_IMU_FAIL", "SIM_MAG_FAIL",
            "SIM_RNG_FAIL", "SIM_FLOW_FAIL", "SIM_CAM_FAIL", "SIM_IMU_BIAS_X", "SIM_IMU_BIAS_Y", "SIM_IMU_BIAS_Z",
            "SIM_MAG_DIST_N", "SIM_MAG_DIST_E", "SIM_MAG_DIST_D", "SIM_MOT1_EFF", "SIM_MOT2_EFF", "SIM_MOT3_EFF",
            "SIM_MOT4_EFF", "SIM_TGT_SPEED", "SIM_FLOOR_TEX", "SIM_LOCKSTEP_TMO", "SIM_SEED"]


def _server():
    wire = Wire()
    mav = mavlink.MAVLink(wire, srcSystem=200, srcComponent=1)
    texts = []
    params = SimParams()
    return params, ParamServer(params, mav, lambda sev, text: texts.append(text), 200), wire, texts


def _client_msg(builder):
    """A message as a ground station would send it (packed and parsed, so it is what arrives)."""
    enc = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    msg = builder(enc)
    return arrived(msg, enc)


def test_table_has_the_required_parameters_with_sane_metadata():
    names = [p.name for p in PARAM_TABLE]
    assert len(names) == len(set(names))
    for name in REQUIRED:
        assert name in names
    for p in PARAM_TABLE:
        assert len(p.name) <= 16 and p.name.startswith("SIM_")
        assert p.lo <= p.default <= p.hi
        assert p.doc and "\n" not in p.doc
    # values live as REAL32, what the wire carries
    assert SimParams()["SIM_LOCKSTEP_TMO"] == real32(0.05)


def test_bounds_sent_as_real32_are_accepted():
    p = SimParams()
    assert p.set("SIM_LOCKSTEP_TMO", real32(0.001)) == real32(0.001)
    assert p.set("SIM_WIND_N", real32(-15.0)) == -15.0


def test_set_checks_range_nan_integers_and_names():
    p = SimParams()
    assert p.set("SIM_WIND_N", 0.55) == real32(0.55)
    with pytest.raises(ParamError, match=r"SIM_WIND_N.*outside its range"):
        p.set("SIM_WIND_N", 100.0)
    with pytest.raises(ParamError, match="not a finite number"):
        p.set("SIM_GUST", float("nan"))
    with pytest.raises(ParamError, match="whole number"):
        p.set("SIM_IMU_FAIL", 1.5)
    with pytest.raises(ParamError, match="unknown"):
        p.set("SIM_NOPE", 1.0)
    assert p["SIM_WIND_N"] == real32(0.55) and p["SIM_GUST"] == 0.0 and p["SIM_IMU_FAIL"] == 0.0


def test_overrides_are_checked_too():
    with pytest.raises(ParamError):
        SimParams({"SIM_MOT1_EFF": 2.0})
    assert SimParams({"SIM_SEED": 42})["SIM_SEED"] == 42.0


def test_listeners_hear_changes_only():
    p = SimParams()
    heard = []
    p.add_listener(lambda n, v: heard.append((n, v)))
    p.set("SIM_GUST", 0.3)
    p.set("SIM_GUST", 0.3)
    with pytest.raises(ParamError):
        p.set("SIM_GUST", -1.0)
    assert heard == [("SIM_GUST", real32(0.3))]


def test_request_list_sends_every_parameter_as_real32():
    params, server, wire, _ = _server()
    assert server.handle(_client_msg(lambda e: e.param_request_list_encode(200, 1)))
    msgs = wire.messages()
    assert [m.param_id for m in msgs] == [p.name for p in PARAM_TABLE]
    assert all(m.param_type == mavlink.MAV_PARAM_TYPE_REAL32 and m.param_count == len(PARAM_TABLE) for m in msgs)
    assert [m.param_index for m in msgs] == list(range(len(PARAM_TABLE)))
    assert all(m.get_srcSystem() == 200 for m in msgs)


def test_request_read_by_name_and_index():
    params, server, wire, texts = _server()
    server.handle(_client_msg(lambda e: e.param_request_read_encode(200, 1, b"SIM_LOCKSTEP_TMO", -1)))
    (m,) = wire.messages()
    assert m.param_id == "SIM_LOCKSTEP_TMO" and m.param_value == pytest.approx(0.05)
    i = params.index("SIM_GUST")
    server.handle(_client_msg(lambda e: e.param_request_read_encode(200, 1, b"", i)))
    (m,) = wire.messages()
    assert m.param_id == "SIM_GUST" and m.param_index == i
    server.handle(_client_msg(lambda e: e.param_request_read_encode(200, 1, b"SIM_NOPE", -1)))
    assert wire.messages() == [] and "unknown parameter SIM_NOPE" in texts[-1]


def test_param_set_changes_the_value_and_answers_with_it():
    params, server, wire, texts = _server()
    server.handle(_client_msg(lambda e: e.param_set_encode(200, 1, b"SIM_WIND_E", 0.45, mavlink.MAV_PARAM_TYPE_REAL32)))
    (m,) = wire.messages()
    assert m.param_id == "SIM_WIND_E" and m.param_value == pytest.approx(0.45)
    assert params["SIM_WIND_E"] == pytest.approx(0.45)
    assert texts == []


@pytest.mark.parametrize("value", [99.0, float("nan"), -20.0])
def test_param_set_out_of_range_is_refused_with_unchanged_value_and_text(value):
    params, server, wire, texts = _server()
    params.set("SIM_WIND_N", 0.2)
    server.handle(_client_msg(lambda e: e.param_set_encode(200, 1, b"SIM_WIND_N", value, mavlink.MAV_PARAM_TYPE_REAL32)))
    (m,) = wire.messages()
    assert m.param_id == "SIM_WIND_N" and m.param_value == pytest.approx(0.2)
    assert params["SIM_WIND_N"] == pytest.approx(0.2)
    assert texts and "refused" in texts[-1] and "SIM_WIND_N" in texts[-1]


def test_messages_for_another_system_are_not_ours():
    params, server, wire, _ = _server()
    assert not server.handle(_client_msg(lambda e: e.param_request_list_encode(1, 1)))
    assert not server.handle(_client_msg(lambda e: e.param_set_encode(1, 1, b"SIM_GUST", 1.0, 9)))
    assert wire.messages() == [] and params["SIM_GUST"] == 0.0


def test_markdown_table_lists_every_parameter():
    md = param_table_markdown()
    for p in PARAM_TABLE:
        assert f"`{p.name}`" in md
