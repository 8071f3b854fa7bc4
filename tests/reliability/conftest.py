"""Fixtures of the reliability tests: the integration tests' process fixture (every process
started is ended by PID in teardown, its output printed when a test fails)."""
from tests.integration.conftest import pytest_runtest_makereport, start_process  # noqa: F401

import os
import subprocess
from pathlib import Path

import pytest

from tests.integration.conftest import Proc


@pytest.fixture(scope="module")
def module_processes(tmp_path_factory):
    """``start_process`` for module-scoped stacks: same interface, ended by PID at module end."""
    procs: list[Proc] = []
    log_dir = tmp_path_factory.mktemp("procs")

    def start(cmd, *, name: str | None = None, env: dict | None = None, cwd=None) -> Proc:
        cmd = [str(c) for c in cmd]
        label = name or Path(cmd[0]).name
        out_path = log_dir / f"{label}.{len(procs)}.stdout"
        err_path = log_dir / f"{label}.{len(procs)}.stderr"
        full_env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        with open(out_path, "wb") as out, open(err_path, "wb") as err:
            popen = subprocess.Popen(cmd, stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=full_env, cwd=cwd)
        proc = Proc(label, cmd, popen, out_path, err_path)
        procs.append(proc)
        return proc

    start.log_dir = log_dir
    start.procs = procs
    yield start
    for proc in procs:
        proc.kill()
