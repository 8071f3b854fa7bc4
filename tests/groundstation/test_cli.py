"""CLI argument errors, mode names, param files, and failures without a vehicle."""
import json
import time

import pytest

from groundstation import cli
from groundstation.client import mode_custom, mode_name
from groundstation.commands import read_param_file, write_param_file
from groundstation.client import GcsError
from groundstation.runner import free_udp_port


def test_mode_numbers_are_px4s():
    assert mode_custom("STANDBY") == 17039360
    assert mode_custom("TAKEOFF") == 33816576
    assert mode_custom("HOLD") == 50593792
    assert mode_custom("LAND") == 100925440
    assert mode_custom("TRACK") == 134479872
    for name in ("STANDBY", "TAKEOFF", "HOLD", "LAND", "TRACK"):
        assert mode_name(mode_custom(name)) == name
    assert mode_name(65536) == "UNKNOWN(65536)"
    assert mode_name(4 << 16 | 9 << 24) == f"UNKNOWN({4 << 16 | 9 << 24})"


@pytest.mark.parametrize("argv", [
    ["takeoff", "abc"], ["takeoff", "-1"], ["target", "circle"], ["target", "hexagon", "--speed", "1"],
    ["wind", "1"], ["wind", "nan", "0"], ["param", "set", "X"], ["run", "--wind", "1"],
    ["run", "--trajectory", "spiral"], ["nocommand"], [],
])
def test_bad_arguments_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    assert exc.value.code == 2
    assert "usage" in capsys.readouterr().err


def test_no_vehicle_is_a_clear_error_within_a_few_seconds(capsys):
    port = free_udp_port()
    t0 = time.monotonic()
    code = cli.main(["--vehicle-url", f"udpout:127.0.0.1:{port}", "--timeout", "1", "arm"])
    assert code == 1
    assert time.monotonic() - t0 < 3.0
    assert "no vehicle" in capsys.readouterr().err


def test_no_vehicle_json(capsys):
    port = free_udp_port()
    code = cli.main(["--vehicle-url", f"udpout:127.0.0.1:{port}", "--timeout", "0.5", "--json", "status"])
    assert code == 1
    out = json.loads(capsys.readouterr().out)
    assert out["ok"] is False and out["command"] == "status" and "HEARTBEAT" in out["message"]


def test_no_simulator_for_target(capsys):
    port = free_udp_port()
    code = cli.main(["--sim-url", f"udpout:127.0.0.1:{port}", "--timeout", "0.5", "target", "circle", "--speed", "1"])
    assert code == 1
    assert "ground target" in capsys.readouterr().err


def test_bad_waypoint_file_fails_before_connecting(tmp_path, capsys):
    f = tmp_path / "w.csv"
    f.write_text("1,2\nfoo,bar\n")
    code = cli.main(["--timeout", "0.5", "target", "waypoints", str(f), "--speed", "1"])
    assert code == 1
    assert f"{f}:2" in capsys.readouterr().err


def test_param_file_round_trip_and_errors(tmp_path):
    f = tmp_path / "p.parm"
    write_param_file(str(f), {"B_PARAM": 2.5, "A_PARAM": -1e-3}, "test")
    assert read_param_file(str(f)) == [("A_PARAM", -1e-3), ("B_PARAM", 2.5)]
    g = tmp_path / "g.parm"
    g.write_text("# comment\nX 1 # trailing\nY,2\n\nZ notanumber\n")
    with pytest.raises(GcsError, match=r"g.parm:5: value of Z"):
        read_param_file(str(g))
    g.write_text("X 1 2\n")
    with pytest.raises(GcsError, match=r":1: expected 'NAME VALUE'"):
        read_param_file(str(g))
    g.write_text("X inf\n")
    with pytest.raises(GcsError, match="finite"):
        read_param_file(str(g))


def test_unreadable_and_binary_param_and_waypoint_files_are_clear_errors(tmp_path):
    from groundstation.trajectory import TrajectoryError, load_waypoint_file

    missing = tmp_path / "none.parm"
    binary = tmp_path / "bin.parm"
    binary.write_bytes(b"\xff\xfe\x00 not utf-8 \x80")
    with pytest.raises(GcsError, match=r"none.parm: cannot read parameter file \(No such file"):
        read_param_file(str(missing))
    with pytest.raises(GcsError, match=r"bin.parm: not a text file"):
        read_param_file(str(binary))
    with pytest.raises(TrajectoryError, match=r"none.parm: cannot read waypoint file \(No such file"):
        load_waypoint_file(str(missing))
    with pytest.raises(TrajectoryError, match=r"bin.parm: not a text file"):
        load_waypoint_file(str(binary))


def test_param_load_with_a_bad_file_exits_1(tmp_path, capsys):
    g = tmp_path / "bad.parm"
    g.write_text("TOO_LONG_NAME_FOR_MAVLINK 1\n")
    assert cli.main(["--timeout", "0.5", "param", "load", str(g)]) == 1
    assert "longer than 16" in capsys.readouterr().err


def test_report_of_a_missing_run_dir(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "nothing")]) == 1
    assert "no such tlog" in capsys.readouterr().err
