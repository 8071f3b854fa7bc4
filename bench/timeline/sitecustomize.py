"""The lockstep timeline tracer of ``bench/bench_timeline.py`` (a profiling aid, never loaded
by the programs themselves): put this directory first on PYTHONPATH and set
``QUADTRACK_TIMELINE=DIR``, and every Python process started so (quad-gcs run's quad-sitl and
quad-autopilot) records, on the monotonic clock both programs share (``perf_counter_ns``):

* each ``mavio.spin.SpinWait.wait``'s entry and return (kinds 1, 2 = data, 3 = timed out),
* each lockstep send (kind 4: quad-sitl's HIL_SENSOR, quad-autopilot's HIL_ACTUATOR_CONTROLS),
* named calls (kind >= 10; their names in the file's ``#`` lines): start time and duration,
* each wait's outcome (kind 5 at its return: the duration field is ``code * 2**32 + the longest
  sched_yield of the wait in ns``, code 0 hit, 1 miss, 2 block, 3 contended, 4 work, 5 timeout)
  and the CPU it returned on (kind 6, the CPU in the duration field),
* in quad-gcs (``groundstation.client``'s readers): each reader's time on a CPU, from its wait's
  return to its next wait (kind 7: start, duration; kind 8 at the same start: the CPU, and the
  link's file descriptor times 1024 added; kind 9: a drain's sched_yield between two datagrams,
  start and duration, a gap in that run),

into ``DIR/<program>-<pid>.txt`` at exit. The wrappers cost ~0.3 us a call. The modules are
patched as they are first imported (a meta-path finder), so nothing of the programs changes.
"""
import atexit
import importlib.abc
import importlib.machinery
import os
import sys
import time

_DIR = os.environ.get("QUADTRACK_TIMELINE")

# module -> [(class, method, kind or None for a named call)]
_SEND = 4
_TARGETS = {
    "sitl.link": [("AutopilotLink", "send_tick", _SEND), ("AutopilotLink", "send_hil_sensor", _SEND),
                  ("ControlLink", "send_tick", None)],
    "sitl.app": [("Runner", "_poll_control", None), ("Runner", "_send_control", None),
                 ("Runner", "_check_peer", None)],
    "sitl.simulation": [("Simulation", "prepare", None), ("Simulation", "complete_truth", None),
                        ("Simulation", "camera_work", None)],
    "autopilot.services.sim_link": [("SimLink", "send_actuators", _SEND), ("SimLink", "heartbeat_due", None)],
    "autopilot.app": [("Autopilot", m, None) for m in ("_periodic", "_broadcast", "_fuse_aiding", "_read_early",
                                                      "_update_health", "_flush_announcements")],
    "autopilot.estimation.ekf": [("Ekf", m, None) for m in ("predict_covariance", "update_mag", "update_range",
                                                           "update_flow", "update_target")],
}

if _DIR:
    _events: list[tuple[int, int, int]] = []
    _names: dict[str, int] = {}
    _ns = time.perf_counter_ns
    _prog = os.path.basename(sys.argv[0]) if sys.argv and sys.argv[0] else "python"

    def _dump() -> None:
        if not _events:
            return
        with open(os.path.join(_DIR, f"{_prog}-{os.getpid()}.txt"), "w") as fh:
            for name, kind in _names.items():
                fh.write(f"# {kind} {name}\n")
            fh.writelines(f"{k} {t} {d}\n" for k, t, d in _events)

    atexit.register(_dump)

    def _wrap(cls, method: str, kind) -> None:
        orig = getattr(cls, method, None)
        if orig is None:
            return
        if kind is None:
            kind = _names.setdefault(f"{cls.__name__}.{method}", 10 + len(_names))
        after = kind == _SEND

        def wrapper(*args, _orig=orig, _kind=kind, _after=after, **kwargs):
            t = _ns()
            out = _orig(*args, **kwargs)
            t1 = _ns()
            _events.append((_kind, t1 if _after else t, t1 - t))
            return out

        setattr(cls, method, wrapper)

    try:
        import ctypes

        _getcpu = ctypes.CDLL(None, use_errno=True).sched_getcpu
    except (OSError, AttributeError):
        def _getcpu():
            return -1
    _OUTCOMES = ("hit", "miss", "block", "contended", "work", "timeout")
    _longest = [0]

    def _timed_yield(_y=getattr(os, "sched_yield", lambda: None)):
        t = _ns()
        _y()
        d = _ns() - t
        if d > _longest[0]:
            _longest[0] = d

    def _patch_spin(module) -> None:
        orig = module.SpinWait.wait

        def wait(self, timeout, work=None, _orig=orig):
            if self._yield is not _timed_yield:
                self._yield = _timed_yield
            stats = self.stats
            before = [stats[k] for k in _OUTCOMES]
            _longest[0] = 0
            _events.append((1, _ns(), 0))
            ready = _orig(self, timeout, work) if work is not None else _orig(self, timeout)
            t = _ns()
            _events.append((2 if ready else 3, t, 0))
            # contended first: a contended spin also counts a miss (it then blocked)
            code = 3 if stats["contended"] != before[3] else next(
                (i for i, k in enumerate(_OUTCOMES) if stats[k] != before[i]), 6)
            _events.append((5, t, (code << 32) + _longest[0]))
            _events.append((6, t, _getcpu()))
            return ready

        module.SpinWait.wait = wait

    def _patch_reader(module) -> None:
        """quad-gcs's readers: each one's time on a CPU (its wait's return -> its next wait)."""
        link = module.Link
        orig_wait, orig_recv = link.wait, link.recv
        since = {}

        def wait(self, timeout, _orig=orig_wait):
            fd = self.fileno()
            t = _ns()
            start = since.pop(fd, None)
            if start is not None:
                _events.append((7, start[0], t - start[0]))
                _events.append((8, start[0], start[1] + 1024 * fd))
            ready = _orig(self, timeout)
            if ready:
                since[fd] = (_ns(), _getcpu())
            return ready

        link.wait = wait

    def _patch_drain(module) -> None:
        """quad-gcs's readers on a wall period: each drain's time on a CPU (kinds 7, 8 as above)."""
        client = getattr(module, "MavClient", None)
        orig = getattr(client, "_drain", None)
        if orig is None:
            return

        def drain(self, _orig=orig):
            t, cpu = _ns(), _getcpu()
            n = self.wakeups
            out = _orig(self)
            if self.wakeups != n:
                _events.append((7, t, _ns() - t))
                _events.append((8, t, cpu + 1024 * self.link.fileno()))
            return out

        client._drain = drain
        orig_yield = module._sched_yield

        def timed_yield(_y=orig_yield):
            t = _ns()
            _y()
            _events.append((9, t, _ns() - t))     # off the CPU (the reader yielded): a gap in its run

        module._sched_yield = timed_yield

    def _patch(name: str, module) -> None:
        if name == "mavio.spin":
            _patch_spin(module)
            return
        if name == "mavio.link":
            if _prog == "quad-gcs":
                _patch_reader(module)
            return
        if name == "groundstation.client":
            if _prog == "quad-gcs":
                _patch_drain(module)
            return
        for cls_name, method, kind in _TARGETS[name]:
            cls = getattr(module, cls_name, None)
            if cls is not None:
                _wrap(cls, method, kind)

    class _Finder(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path, target=None):
            if name not in ("mavio.spin", "mavio.link", "groundstation.client") and name not in _TARGETS:
                return None
            spec = importlib.machinery.PathFinder.find_spec(name, path)
            if spec is None or spec.loader is None:
                return spec
            exec_module = spec.loader.exec_module

            def patched(module, _exec=exec_module, _name=name):
                _exec(module)
                _patch(_name, module)

            spec.loader.exec_module = patched
            return spec

    sys.meta_path.insert(0, _Finder())
