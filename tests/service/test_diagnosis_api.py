"""GET /diagnosis on a real service: one at a time, cancelled when nobody waits for it."""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager

import httpx
import pytest
from service_support import get, wait_for, windows_done

from recordings import bundled
from service.api.app import create_app
from service.api.server import Server
from service.pipeline import build_pipeline
from service.settings import Settings


@contextmanager
def replaying(effects=(), window=0.5):
    """The bundled long flight replayed fast into a real service; yields (client, app, server)."""
    settings = Settings(replay=str(bundled("long_flight.mcap")), speed=50.0, effects=effects, max_backlog=100,
                        window=window, step=window / 2)
    pipeline = build_pipeline(settings)
    pipeline.open()
    app = create_app(settings, pipeline)
    server = Server(app, "127.0.0.1", 0)
    server.start()
    try:
        with httpx.Client(base_url=f"http://127.0.0.1:{server.port}", timeout=120.0) as client:
            windows_done(client, expected=2)
            yield client, app, server
    finally:
        server.stop()
        pipeline.stop()


def _running(app):
    runs = getattr(app.state, "diagnosis_runs", None)
    return None if runs is None else runs.current


@pytest.mark.slow
def test_one_diagnosis_at_a_time_and_an_abandoned_one_is_cancelled():
    # the base model on a flight with a gyro lag and a trim, 2 s windows: a diagnosis of many refits,
    # seconds long, so that an abandoned one has far to go when its client leaves
    with replaying(window=2.0) as (client, app, server):
        t = time.monotonic()
        whole = get(client, "/diagnosis").json()
        full = time.monotonic() - t
        assert whole["candidates"][0]["significant"] and whole["adequate"] is False
        refits = sum(c["refitted"] for c in whole["candidates"])
        assert refits >= 3

        # a second request while one runs: 409, with the reason
        answers = {}
        first = threading.Thread(target=lambda: answers.setdefault("first", client.get("/diagnosis")))
        first.start()
        wait_for(lambda: _running(app) is not None, what="the first diagnosis to start")
        with httpx.Client(base_url=client.base_url, timeout=30.0) as other:
            busy = other.get("/diagnosis")
        assert busy.status_code == 409 and "running" in busy.json()["detail"]
        first.join()
        assert answers["first"].status_code == 200
        assert answers["first"].json()["candidates"] == whole["candidates"]     # the same data, the same answer

        # a client that gives up: its diagnosis stops at its next screen or refit, long before it would end
        t = time.monotonic()
        with httpx.Client(base_url=client.base_url, timeout=0.3) as impatient:
            with pytest.raises(httpx.ReadTimeout):
                impatient.get("/diagnosis")
        left = time.monotonic()
        wait_for(lambda: _running(app) is None, timeout=full, what="the abandoned diagnosis to stop")
        after, rest = time.monotonic() - left, full - (left - t)
        assert after < 0.5 * rest, (after, rest)
        assert get(client, "/diagnosis", params={"max_refits": 0}).status_code == 200   # free again


@pytest.mark.slow
def test_stopping_the_server_cancels_a_running_diagnosis():
    # 1 s windows: a diagnosis longer than the server's 2 s of grace for open requests
    with replaying(window=1.0) as (client, app, server):
        t = time.monotonic()
        get(client, "/diagnosis")
        full = time.monotonic() - t
        answers = {}
        waiting = threading.Thread(target=lambda: answers.setdefault("r", _quietly(client)), daemon=True)
        waiting.start()
        wait_for(lambda: _running(app) is not None, what="a diagnosis to start")
        run = _running(app)
        t = time.monotonic()
        server.stop()
        stopped = time.monotonic() - t
        assert stopped < 5.0                      # the server's grace for open requests, then it cancels them
        # the diagnosis stops at its next screen or refit (one refit of a 1 s window: a second or two)
        assert run.finished.wait(10.0), "the diagnosis went on after the server stopped"
        assert run.cancelled.is_set() or full < stopped + 1.0, (full, stopped)


def _quietly(client):
    try:
        return client.get("/diagnosis")
    except httpx.HTTPError as exc:
        return exc


@pytest.mark.slow
def test_diagnosis_options_are_checked_and_a_refit_budget_leaves_no_verdict_of_adequacy():
    with replaying(effects=("trim", "gyro_dynamics", "accel_dynamics")) as (client, app, server):
        d = get(client, "/diagnosis", params={"max_refits": 0}).json()
        assert not any(c["refitted"] for c in d["candidates"])
        assert all(c["error"] is None or c["error"].startswith("not tried") for c in d["candidates"])
        d = get(client, "/diagnosis", params={"time_limit": 1e-6}).json()
        assert d["adequate"] is False and "time limit" in d["summary"]
        for bad in ({"max_refits": -1}, {"time_limit": 0}, {"max_refits": "some"}):
            assert client.get("/diagnosis", params=bad).status_code == 422
