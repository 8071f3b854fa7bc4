"""The sensor-link failsafe as logic: the IMU sample loss the input gate measures, and the
commander's HOLD-then-LAND on a degraded link (the flight through a lossy proxy is in
test_realtime_faults.py)."""
import random

from autopilot.commander import Commander, CommanderConfig, FlightInputs, Mode
from autopilot.inputs import InputGate, SampleLoss, Verdict

G = (0.0, 0.0, -9.80665)


def _feed(gate: InputGate, seconds: float, loss: float, rng: random.Random, t0: int = 4000) -> int:
    t = t0
    for _ in range(int(seconds * 250)):
        if rng.random() >= loss:
            gate.imu(t, G, (0.0, 0.0, 0.0), None, 0x3F)
        t += 4000
    return t


def test_gate_measures_the_missing_samples_of_each_second():
    rng = random.Random(3)
    gate = InputGate()
    t = _feed(gate, 2.0, 0.0, rng)
    assert gate.loss.fraction == 0.0
    t = _feed(gate, 2.0, 0.3, rng, t)
    assert 0.22 < gate.loss.fraction < 0.38
    t = _feed(gate, 2.0, 0.05, rng, t)
    assert gate.loss.fraction < 0.12
    # a resent sample (lockstep) is a REPEAT and no loss; a SITL restart starts a new window
    assert gate.imu(t - 4000, G, (0.0, 0.0, 0.0), None, 0x3F)[0] == Verdict.REPEAT
    gate.imu(4000, G, (0.0, 0.0, 0.0), None, 0x3F | (1 << 31))
    assert gate.loss._count == 1


def test_sample_loss_windows():
    s = SampleLoss(window_s=1.0)
    for k in range(0, 252):            # every other sample of 2 ms: half are missing
        s.add(1000 + 4000 * k if k % 2 else 1000 + 4000 * k - 2000)
    assert 0.45 < s.fraction < 0.55
    s.reset()
    for k in range(300):
        s.add(4000 * k)
    assert s.fraction == 0.0


def _inputs(t, loss, **kw):
    base = dict(t=t, range_age_s=0.0, flow_age_s=0.0, estimator_healthy=True, target_valid=True,
                battery_pct=90.0, gcs_lost=False, takeoff_done=False, touchdown=False, imu_loss=loss)
    base.update(kw)
    return FlightInputs(**base)


def _flying(mode=Mode.TRACK, **cfg) -> Commander:
    c = Commander(CommanderConfig(**cfg))
    c.arm(())
    c.takeoff(None)
    c.update(_inputs(0.1, 0.0, takeoff_done=True))
    if mode == Mode.TRACK:
        assert c.set_mode(Mode.TRACK, target_valid=True).accepted
    c.drain_messages()
    return c


def test_degraded_link_holds_then_lands_and_says_why():
    c = _flying(fs_link_loss=0.2, fs_link_land_t=3.0)
    c.update(_inputs(1.0, 0.1))
    assert c.mode == Mode.TRACK                       # 10 %: below the threshold
    c.update(_inputs(2.0, 0.31))
    assert c.mode == Mode.HOLD and c.last_failsafe == "link"
    texts = [t for _, t in c.drain_messages()]
    assert any("sensor link degraded (31% of IMU samples lost)" in t for t in texts), texts
    c.update(_inputs(4.9, 0.3))
    assert c.mode == Mode.HOLD
    c.update(_inputs(5.0, 0.3))
    assert c.mode == Mode.LAND
    assert any("still degraded after 3 s" in t for _, t in c.drain_messages())


def test_a_recovered_link_cancels_the_landing_and_off_means_off():
    c = _flying(fs_link_loss=0.2, fs_link_land_t=3.0)
    c.update(_inputs(1.0, 0.4))
    assert c.mode == Mode.HOLD
    c.update(_inputs(2.0, 0.15))                      # above half the threshold: still degraded
    c.update(_inputs(2.5, 0.05))
    assert any("recovered" in t for _, t in c.drain_messages())
    c.update(_inputs(10.0, 0.05))
    assert c.mode == Mode.HOLD                        # no landing once recovered
    off = _flying(fs_link_loss=0.0)
    off.update(_inputs(1.0, 0.9))
    assert off.mode == Mode.TRACK
    landing = _flying(fs_link_loss=0.2)
    landing.set_mode(Mode.LAND)
    landing.drain_messages()
    landing.update(_inputs(1.0, 0.5))
    assert landing.mode == Mode.LAND
    assert any("LAND continues" in t for _, t in landing.drain_messages())
