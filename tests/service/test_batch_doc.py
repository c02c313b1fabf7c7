"""docs/batch.md holds: its cluster commands (``dask scheduler``, ``dask worker``) run as quoted
(a free port instead of 8786, no scheduler dashboard) and make a cluster that ``spinfit batch``
uses through ``--scheduler``; every example the page quotes is what the commands print on it
(docs/batch_examples.py --check)."""

from __future__ import annotations

import os
import re
import shlex
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.xdist_group("dask"), pytest.mark.slow]    # beside the other Dask tests

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "batch.md"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def quoted_command(program: str) -> tuple[dict, list[str]]:
    """The environment settings and the argv of the page's ``$ ... dask PROGRAM ...`` line."""
    lines = [ln[2:] for ln in DOC.read_text().splitlines() if re.match(rf"\$ (\w+=\S+ )*dask {program} ", ln)]
    assert len(lines) == 1, f"docs/batch.md should quote one 'dask {program}' command, it quotes {len(lines)}"
    words = shlex.split(lines[0])
    env = dict(w.split("=", 1) for w in words if re.fullmatch(r"\w+=\S+", w))
    return env, [w for w in words if not re.fullmatch(r"\w+=\S+", w)]


def start(argv: list[str], env: dict, folder: Path) -> subprocess.Popen:
    exe = Path(sys.executable).parent / argv[0]           # the ``dask`` of this environment
    log = open(folder / f"{argv[1]}.log", "w")
    return subprocess.Popen([str(exe), *argv[1:]], cwd=folder, env={**os.environ, **env}, stdout=log,
                            stderr=subprocess.STDOUT)


def stop(p: subprocess.Popen) -> None:
    p.terminate()
    try:
        p.wait(timeout=20)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """The page's scheduler and worker commands, started; yields the scheduler's address."""
    folder = tmp_path_factory.mktemp("cluster")            # not the repository: spinfit as installed
    port = free_port()
    env, scheduler = quoted_command("scheduler")
    scheduler = [w.replace("8786", str(port)) for w in scheduler] + ["--dashboard-address", ":0"]
    wenv, worker = quoted_command("worker")
    worker = [w.replace("HOST", "127.0.0.1").replace("8786", str(port)) for w in worker]
    procs = [start(scheduler, env, folder)]
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                break
            except OSError:
                assert procs[0].poll() is None and time.monotonic() < deadline, (folder / "scheduler.log").read_text()
                time.sleep(0.2)
        procs.append(start(worker, wenv, folder))
        yield f"tcp://127.0.0.1:{port}"
    finally:
        for p in reversed(procs):
            stop(p)


def test_the_pages_cluster_runs_a_batch_and_its_examples_are_what_the_commands_print(cluster):
    from distributed import Client
    with Client(cluster, timeout="20s") as client:
        client.wait_for_workers(2, timeout=60)                  # --nworkers 2: two processes
        assert sorted(client.nthreads().values()) == [1, 1]     # --nthreads 1
        assert set(client.run(lambda: os.environ.get("OPENBLAS_NUM_THREADS")).values()) == {"1"}
    p = subprocess.run([sys.executable, str(ROOT / "docs" / "batch_examples.py"), "--check", "--scheduler", cluster],
                       capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
