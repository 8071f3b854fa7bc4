"""Simulation scheduling and the SIM_* plumbing, on the real vehicle and world files."""
import math

import pytest

from sitl.dynamics import command_for_omega, hover_omega
from sitl.params import SimParams
from sitl.simulation import FIELDS_IMU, FIELDS_MAG, FIELDS_RESET, Simulation, ned_to_geodetic
from sitl.vehicle import load_vehicle
from sitl.world import load_world


@pytest.fixture(scope="module")
def configs():
    return load_vehicle(), load_world()


def make(configs, seed=1, **params):
    vehicle, world = configs
    sim = Simulation(vehicle, world, seed)
    for k, v in params.items():
        sim.params.set(k, v)
    return sim


def hover_command(sim):
    return command_for_omega(sim.vehicle.airframe, hover_omega(sim.vehicle.airframe, sim.world.gravity))


def run(sim, seconds, command=0.0, armed=False):
    outs = []
    for _ in range(int(round(seconds * 1e6 / sim.imu_period_us))):
        outs.append(sim.sample())
        sim.advance([command] * 4, armed)
    return outs


def count(outs, name):
    return sum(1 for o in outs if getattr(o, name) is not None)


def test_rates_per_simulated_second(configs):
    sim = make(configs)
    outs = run(sim, 2.0)
    assert len(outs) == 500                       # HIL_SENSOR: 250 Hz
    assert count(outs, "flow") == 100
    assert count(outs, "distance") == 100
    assert count(outs, "battery") == 4
    assert count(outs, "frame") == 60             # 30 Hz on a 4 ms grid: exact on average
    assert count(outs, "truth") == 100
    times = [o.hil_sensor.time_usec for o in outs]
    assert times == [4000 * k for k in range(500)]
    # every stream starts at t = 0; frames are indexed 0, 1, 2 ...
    first = outs[0]
    assert all(getattr(first, n) is not None for n in ("flow", "distance", "battery", "frame", "truth"))
    frames = [o.frame for o in outs if o.frame is not None]
    assert [f.index for f in frames] == list(range(60))
    gaps = {b.time_usec - a.time_usec for a, b in zip(frames, frames[1:])}
    assert gaps <= {32000, 36000}


def test_messages_of_a_tick_are_stamped_with_its_time(configs):
    sim = make(configs)
    for o in run(sim, 0.5):
        for name in ("flow", "distance", "battery", "frame", "truth"):
            part = getattr(o, name)
            if part is not None:
                assert part.time_usec == o.time_usec == o.hil_sensor.time_usec


def test_sample_is_computed_once_per_tick(configs):
    sim = make(configs)
    a = sim.sample()
    b = sim.sample()                              # a lockstep resend: the same sample, no new noise
    assert a is b
    sim.advance([0.0] * 4, False)
    assert sim.sample().time_usec == a.time_usec + 4000


def test_reset_bit_on_the_first_tenth_of_a_second_only(configs):
    sim = make(configs)
    flags = [o.hil_sensor.fields_updated for o in run(sim, 0.2)]
    assert all(f & FIELDS_RESET for f in flags[:25])
    assert not any(f & FIELDS_RESET for f in flags[25:])
    assert all(f & FIELDS_IMU == FIELDS_IMU and f & FIELDS_MAG == FIELDS_MAG for f in flags)


def test_accelerometer_at_rest_reads_minus_g(configs):
    sim = make(configs)
    outs = run(sim, 1.0)
    az = sum(o.hil_sensor.zacc for o in outs) / len(outs)
    assert az == pytest.approx(-sim.world.gravity, abs=0.1)


def test_same_seed_same_samples_other_seed_other_samples(configs):
    a = [o.hil_sensor for o in run(make(configs, seed=5), 0.2)]
    b = [o.hil_sensor for o in run(make(configs, seed=5), 0.2)]
    c = [o.hil_sensor for o in run(make(configs, seed=6), 0.2)]
    assert a == b
    assert a != c


def test_motors_follow_commands_only_when_armed(configs):
    sim = make(configs)
    run(sim, 1.0, command=1.0, armed=False)
    assert sim.dynamics.landed and sim.dynamics.position[2] == 0.0
    run(sim, 1.0, command=hover_command(sim) * 1.2, armed=True)
    assert not sim.dynamics.landed and sim.dynamics.position[2] < -0.1


def test_camera_sees_the_target_on_climbing_and_measures_depth(configs):
    sim = make(configs, SIM_NOISE_SCALE=0.0)
    outs = run(sim, 1.0, command=hover_command(sim) * 1.15, armed=True)
    seen = [o.frame for o in outs if o.frame is not None and o.frame.landing_target is not None]
    assert seen, "the target at the origin is straight below the climbing vehicle"
    last = seen[-1]
    height = -last.position[2]
    lt = last.landing_target
    assert lt["z"] == pytest.approx(height, rel=0.05)
    assert abs(lt["angle_x"]) < 0.02 and abs(lt["angle_y"]) < 0.02


def test_wind_parameters_reach_the_world(configs):
    sim = make(configs)
    sim.params.set("SIM_WIND_N", 0.5)
    sim.params.set("SIM_WIND_E", -0.25)
    outs = run(sim, 0.1)
    truths = [o.truth for o in outs if o.truth is not None]
    assert truths[-1].wind == pytest.approx((0.5, -0.25, 0.0))


def test_failures_stop_streams(configs):
    sim = make(configs, SIM_IMU_FAIL=1, SIM_MAG_FAIL=1, SIM_RNG_FAIL=1, SIM_FLOW_FAIL=1, SIM_CAM_FAIL=1)
    outs = run(sim, 1.0)
    assert len(outs) == 250                       # HIL_SENSOR still paces the lockstep
    assert all(o.hil_sensor.fields_updated & (FIELDS_IMU | FIELDS_MAG) == 0 for o in outs)
    assert count(outs, "distance") == count(outs, "flow") == count(outs, "frame") == 0
    sim.params.set("SIM_IMU_FAIL", 0)             # changes apply while running
    o = run(sim, 0.004)[0]
    assert o.hil_sensor.fields_updated & FIELDS_IMU == FIELDS_IMU


def test_imu_fault_bias_is_added(configs):
    sim = make(configs, SIM_NOISE_SCALE=0.0)
    base = run(sim, 0.1)[-1].hil_sensor
    sim.params.set("SIM_IMU_BIAS_X", 2.0)
    sim.params.set("SIM_GYR_BIAS_Z", 0.5)
    sim.params.set("SIM_IMU_FAIL", 3)
    biased = run(sim, 0.004)[0].hil_sensor
    assert biased.xacc - base.xacc == pytest.approx(2.0, abs=1e-3)
    assert biased.zgyro - base.zgyro == pytest.approx(0.5, abs=1e-3)


def test_textureless_floor_invalidates_flow(configs):
    sim = make(configs)
    run(sim, 1.0, command=hover_command(sim) * 1.15, armed=True)   # in the air, in range
    flows = [o.flow.sample.quality for o in run(sim, 0.2, command=hover_command(sim), armed=True) if o.flow]
    assert flows and all(q > 0 for q in flows)
    sim.params.set("SIM_FLOOR_TEX", 0)
    flows = [o.flow.sample.quality for o in run(sim, 0.2, command=hover_command(sim), armed=True) if o.flow]
    assert flows and all(q == 0 for q in flows)


def test_target_follows_a_path_at_the_set_speed(configs):
    sim = make(configs)
    sim.target.set_path([(0.0, 0.0), (10.0, 0.0)])
    sim.params.set("SIM_TGT_SPEED", 0.5)
    truths = [o.truth for o in run(sim, 2.0) if o.truth is not None]
    travelled = truths[-1].target_position[0] - truths[0].target_position[0]
    assert travelled == pytest.approx(0.5 * (truths[-1].time_usec - truths[0].time_usec) * 1e-6, rel=1e-6)
    assert truths[-1].target_velocity[0] == pytest.approx(0.5)


def test_motor_failure_scales_thrust(configs):
    sim = make(configs, SIM_MOT1_EFF=0.0)
    run(sim, 0.5, command=hover_command(sim) * 1.3, armed=True)
    roll, pitch, _ = sim.dynamics.euler()
    assert abs(roll) + abs(pitch) > 0.05        # a dead motor tips the vehicle


def test_physics_rate_override(configs):
    vehicle, world = configs
    sim = Simulation(vehicle, world, 1, physics_rate=500.0)
    assert sim.substeps == 2 and sim.physics_dt == pytest.approx(0.002)


def test_params_given_are_used(configs):
    vehicle, world = configs
    params = SimParams({"SIM_WIND_E": 1.0})
    sim = Simulation(vehicle, world, 1, params)
    assert sim.wind.steady == (0.0, 1.0, 0.0)


def test_ned_to_geodetic_near_the_origin():
    lat, lon, alt = ned_to_geodetic(47.397742, 8.545594, 0.0, 111.0, 0.0, -2.0)
    assert lat - 47.397742 == pytest.approx(111.0 / 6378137.0 * 180 / math.pi)
    assert lon == 8.545594 and alt == 2.0


def test_prepare_is_the_same_flight(configs):
    """quad-sitl draws the next period's wind (prepare) while the autopilot computes: the same
    draws in the same order, so the very same outputs, resends (repeated samples) included."""
    vehicle, world = configs
    plain = make(configs, 4, SIM_GUST=0.4, SIM_WIND_N=0.5)
    early = make(configs, 4, SIM_GUST=0.4, SIM_WIND_N=0.5)
    hover = command_for_omega(vehicle.airframe, hover_omega(vehicle.airframe, world.gravity))
    for k in range(600):
        a = plain.sample()
        early.prepare()
        b = early.sample()
        early.prepare()                          # twice, as after a resend: drawn once
        assert early.sample() == b
        assert a.hil_sensor == b.hil_sensor and a.truth == b.truth
        cmds = [hover * (1.05 if k < 200 else 1.0) + 0.01 * math.sin(0.05 * k + i) for i in range(4)]
        plain.advance(cmds, True)
        early.advance(cmds, True)
    assert plain.dynamics.position == early.dynamics.position
    assert plain.wind.last == early.wind.last and plain.wind.last != plain.wind.steady


def test_truth_after_send_is_the_truth_of_the_tick(configs):
    """quad-sitl's lockstep builds the ground stations' truth once the HIL_SENSOR is out
    (truth_after_send, complete_truth): the same TruthOut as in sample(), nothing else moved; a
    truth not completed before the next advance is dropped, never built from a later state."""
    a, b = make(configs), make(configs)
    b.truth_after_send = True
    cmd = hover_command(a)
    truths = dropped = 0
    for k in range(300):
        oa, ob = a.sample(), b.sample()
        assert ob.truth is None and oa.hil_sensor == ob.hil_sensor
        skip = k % 7 == 3                                    # no ground station this tick
        if not skip:
            done = b.complete_truth()
            assert done.truth == oa.truth and b.sample() is done
            truths += oa.truth is not None
        for sim in (a, b):
            sim.advance([cmd * 1.1] * 4, True)
        if skip and oa.truth is not None:
            assert b.complete_truth().truth is None          # dropped, not built from the moved state
            dropped += 1
    assert truths > 40 and dropped > 2 and a.dynamics.position == b.dynamics.position
