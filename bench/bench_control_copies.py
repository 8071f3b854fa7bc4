"""quad-sitl's ground-station copies: their cost per tick, packed by mavio.fastpack against the
former pymavlink ``*_send`` encoding (the baseline, in the same process, alternated), and the
byte stream of a real deterministic flight: identical three ways.

    python bench/bench_control_copies.py [--seconds 8] [--rounds 3] [--signed]

The flight is bench/stack_inprocess.py's (the demo's figure-8, one process, seed 1); every tick
with copies (truth at 50 Hz of simulated time, each camera frame's CAMERA_IMAGE_CAPTURED and
LANDING_TARGET) is kept, then encoded (1) through pymavlink's ``*_send`` as ControlLink did
before (two encoders, 200 and 201), (2) by ``ControlLink.send_tick``, (3) by
``ControlLink.defer_tick`` flushed as the lockstep does (at the wait's first step on two ticks
in three; else by the next output: a STATUSTEXT now and then, or the next tick). The three
streams must be the same bytes; the figures are microseconds per tick with copies (wall time
of this thread, the median of the rounds) and the ratio fastpack / pymavlink.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))


def flight_ticks(seconds: float) -> tuple[list, object]:
    """The ticks with copies of one deterministic in-process demo flight, and the world's origin."""
    import dataclasses

    from stack_inprocess import InProcessStack

    stack = InProcessStack(seed=1)
    kept = []
    sample = stack.sim.sample

    def keep():
        out = sample()
        if out.truth is not None or out.frame is not None:
            # the image is not part of the copies (and the renderer reuses its buffer)
            frame = dataclasses.replace(out.frame, image=None) if out.frame is not None else None
            kept.append(dataclasses.replace(out, frame=frame))
        return out

    stack.sim.sample = keep
    try:
        stack.fly(seconds)
    finally:
        stack.close()
    return kept, stack.sim.world.origin


def _encoders(signed: bool, origin):
    from tests.helpers import control_link_and_reference

    return control_link_and_reference(origin, signed)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=8.0, help="simulated seconds of TRACK")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--signed", action="store_true", help="sign the control link, as quad-gcs run does")
    args = ap.parse_args()
    from mavio.link import mavlink
    from tests.helpers import pymavlink_copies

    ticks, origin = flight_ticks(args.seconds)
    n_truth = sum(t.truth is not None for t in ticks)
    n_frame = sum(t.frame is not None for t in ticks)
    print(f"flight: {len(ticks)} ticks with copies ({n_truth} truth, {n_frame} frames, "
          f"{sum(t.frame is not None and t.frame.landing_target is not None for t in ticks)} LANDING_TARGET); "
          f"signed {args.signed}; load {open('/proc/loadavg').read().split()[0]}")

    # the byte streams, three ways, with a STATUSTEXT (an event) now and then between two ticks
    def event(k):
        return f"tick {k}" if k % 50 == 0 else None

    ctl, sink, ref, ref201, ref_sink = _encoders(args.signed, origin)
    dctl, dsink, *_ = _encoders(args.signed, origin)
    for k, out in enumerate(ticks):
        pymavlink_copies(ref, ref201, origin, out)
        ctl.send_tick(out)
        dctl.defer_tick(out)
        if k % 3:
            dctl.flush()      # the wait's first step; else the next output sends it
        if event(k):
            ref.statustext_send(mavlink.MAV_SEVERITY_INFO, event(k).encode())
            ctl.statustext(mavlink.MAV_SEVERITY_INFO, event(k))
            dctl.statustext(mavlink.MAV_SEVERITY_INFO, event(k))
    ctl.close()
    dctl.close()
    ref_stream = b"".join(ref_sink.frames)
    same = {name: b"".join(s.frames) == ref_stream for name, s in (("send_tick", sink), ("defer_tick", dsink))}
    print(f"streams: pymavlink {len(ref_stream)} bytes in {len(ref_sink.frames)} frames; fastpack send_tick "
          f"{'identical' if same['send_tick'] else 'DIFFERENT'}; defer_tick ({dctl.deferred['in_wait']} from "
          f"the wait, {dctl.deferred['late']} later) {'identical' if same['defer_tick'] else 'DIFFERENT'}")

    # the cost, alternated rounds
    per = {"pymavlink": [], "fastpack": []}
    for _ in range(args.rounds):
        for name in per:
            c, s, r, r201, rs = _encoders(args.signed, origin)
            t0 = time.perf_counter()
            if name == "pymavlink":
                for out in ticks:
                    pymavlink_copies(r, r201, origin, out)
                    # one datagram per tick (the batch the link wrote)
                    s.write(b"".join(rs.frames))
                    rs.frames.clear()
            else:
                for out in ticks:
                    c.send_tick(out)
            per[name].append((time.perf_counter() - t0) / len(ticks) * 1e6)
            c.close()
    a, b = statistics.median(per["pymavlink"]), statistics.median(per["fastpack"])
    print(f"per tick with copies: pymavlink *_send {a:.1f} us, fastpack {b:.1f} us (rounds: "
          + ", ".join(f"{x:.1f}/{y:.1f}" for x, y in zip(per["pymavlink"], per["fastpack"]))
          + f"); fastpack / pymavlink {b / a:.2f}; load {open('/proc/loadavg').read().split()[0]}")


if __name__ == "__main__":
    main()
