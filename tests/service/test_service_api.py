"""The REST API on a real uvicorn: bad requests, tokens, the OpenAPI document, SSE, diagnosis slot."""

from __future__ import annotations

import httpx
import pytest
from helpers import ROCKET
from service_support import NOISE, get, parse_sse, serving, windows_done, write_flight

from estimator.model import effects as catalog
from service.commands.demo import PtyLine
from service.settings import Settings

TOKEN = "s3cret"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    path = tmp_path_factory.mktemp("api") / "flight.mcap"
    write_flight(path, duration=1.0, noise=NOISE, seed=7)
    settings = Settings(replay=str(path), speed=0, effects=("trim",), token=TOKEN)   # a replay skips nothing
    with serving(settings) as c:
        windows_done(c, expected=3)
        yield c


def no_server_error(r: httpx.Response) -> httpx.Response:
    assert r.status_code < 500, (r.request.method, r.request.url, r.status_code, r.text)
    return r


def test_the_openapi_document_describes_every_endpoint(client):
    doc = get(client, "/openapi.json").json()
    paths = doc["paths"]
    expected = {("/health", "get"), ("/ingest", "get"), ("/coefficients/latest", "get"), ("/coefficients", "get"),
                ("/model", "get"), ("/model/effects", "post"), ("/model/effects/{name}", "delete"),
                ("/stream", "get"), ("/diagnosis", "get")}
    assert expected <= {(p, m) for p, ms in paths.items() for m in ms}
    for path, method in expected - {("/stream", "get")}:
        schema = paths[path][method]["responses"]["200"]["content"]["application/json"]["schema"]
        assert "$ref" in schema, (path, schema)
    assert "text/event-stream" in paths["/stream"]["get"]["responses"]["200"]["content"]
    schemas = doc["components"]["schemas"]
    assert {"t_start", "t_end", "V", "qbar", "p", "parameters", "channels", "converged", "fit_seconds"} <= \
        set(schemas["WindowResultModel"]["properties"])
    assert "HTTPBearer" in doc["components"]["securitySchemes"]


def test_read_endpoints(client):
    health = get(client, "/health").json()
    assert health["status"] == "ok" and health["source"] == {**health["source"], "kind": "replay", "state": "ended"}
    assert health["model"]["effects"] == ["trim"]
    ingest = get(client, "/ingest").json()
    assert ingest["source"]["counters"]["imu_frames"] == 1000 and ingest["samples"]["imu_received"] == 1000
    assert ingest["windows"]["fitted"] == 3 and ingest["windows"]["skipped"] == 0
    latest = get(client, "/coefficients/latest").json()
    assert latest["window"] == 2 and latest["effects"] == ["trim"] and "Cm0" in latest["parameters"]
    assert get(client, "/coefficients", params={"since": 0.6}).json()["count"] == 2
    page = get(client, "/coefficients", params={"since": 0.6, "limit": 1}).json()     # oldest first, paged
    assert [w["index"] for w in page["windows"]] == [1] and page["next_after"] == 1 and page["more"]
    page = get(client, "/coefficients", params={"since": 0.6, "limit": 1, "after": 1}).json()
    assert [w["index"] for w in page["windows"]] == [2] and not page["more"]
    assert get(client, "/coefficients", params={"since": 99}).json() == {
        "since": 99.0, "after": None, "count": 0, "next_after": -1, "more": False, "first_held": 0, "missed": None,
        "windows": []}
    model = get(client, "/model").json()
    assert model["effects"] == ["trim"] and set(model["available_effects"]) == set(catalog.names())
    assert {"name": "Cnb", "tied": "-Cma"}.items() <= next(p for p in model["parameters"] if p["name"] == "Cnb").items()


@pytest.mark.parametrize("since", ["abc", "nan", "inf", "-inf", ""])
def test_a_bad_since_is_422(client, since):
    r = no_server_error(client.get("/coefficients", params={"since": since}))
    assert r.status_code == 422 and "since" in r.text
    assert no_server_error(client.get("/stream", params={"since": since})).status_code == 422


@pytest.mark.parametrize("body, reason", [
    (b"{not json", "JSON decode error"),
    (b"", "Field required"),
    (b"[]", "valid dictionary"),
    (b'{"effects": "gyro_bias"}', "Field required"),
    (b'{"effect": 3}', "valid string"),
    (b'{"effect": "gyro_bias", "extra": 1}', "Extra inputs"),
])
def test_malformed_model_requests_are_422_with_a_reason(client, body, reason):
    r = no_server_error(client.post("/model/effects", content=body,
                                    headers={**AUTH, "content-type": "application/json"}))
    assert r.status_code == 422 and reason in r.text, r.text


def test_an_unknown_effect_is_422_naming_the_valid_ones(client):
    r = no_server_error(client.post("/model/effects", json={"effect": "warp_drive"}, headers=AUTH))
    assert r.status_code == 422
    assert "warp_drive" in r.json()["detail"] and all(n in r.json()["detail"] for n in catalog.names())
    r = no_server_error(client.delete("/model/effects/warp_drive", headers=AUTH))
    assert r.status_code == 422 and "gyro_bias" in r.json()["detail"]


def test_changing_the_model_needs_the_token(client):
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"},
                    {"Authorization": TOKEN}, {"Authorization": "Bearer"}):
        r = no_server_error(client.post("/model/effects", json={"effect": "gyro_bias"}, headers=headers))
        assert r.status_code == 401, (headers, r.status_code)
        assert r.headers["www-authenticate"] == "Bearer" and "Authorization: Bearer" in r.json()["detail"]
        assert no_server_error(client.delete("/model/effects/trim", headers=headers)).status_code == 401
    assert get(client, "/model").json()["version"] == 0          # nothing changed


def test_add_and_remove_effects(client):
    r = no_server_error(client.post("/model/effects", json={"effect": "gyro_bias"}, headers=AUTH))
    assert r.status_code == 200 and r.json()["effects"] == ["trim", "gyro_bias"]
    r = no_server_error(client.post("/model/effects", json={"effect": "gyro_bias"}, headers=AUTH))
    assert r.status_code == 409 and "already" in r.json()["detail"]
    r = no_server_error(client.delete("/model/effects/magnus", headers=AUTH))
    assert r.status_code == 404 and "not in the model" in r.json()["detail"]
    r = no_server_error(client.delete("/model/effects/gyro_bias", headers=AUTH))
    assert r.status_code == 200 and r.json()["effects"] == ["trim"]
    health = get(client, "/health").json()
    assert health["model"]["version"] == 2
    assert any("added gyro_bias" in e["message"] for e in health["events"])


def test_unknown_paths_and_methods_are_4xx(client):
    assert no_server_error(client.get("/nope")).status_code == 404
    assert no_server_error(client.put("/model")).status_code == 405
    assert no_server_error(client.get("/coefficients", params={"limit": 0})).status_code == 422


def test_the_stream_sends_window_results_as_server_sent_events(client):
    with client.stream("GET", "/stream", params={"since": -1}) as r:
        assert r.status_code == 200 and r.headers["content-type"].startswith("text/event-stream")
        text = ""
        for chunk in r.iter_text():
            text += chunk
            if len(parse_sse(text)) >= 3:
                break
    events = parse_sse(text)
    windows = get(client, "/coefficients").json()["windows"]
    assert [e["event"] for e in events] == ["window"] * 3
    assert [int(e["id"]) for e in events] == [w["index"] for w in windows]
    assert events[-1]["data"]["parameters"]["Cma"]["value"] == windows[-1]["parameters"]["Cma"]["value"]


def test_before_any_window_latest_is_404_and_nothing_is_500():
    line = PtyLine()
    try:
        with serving(Settings(serial=line.path, vehicle=ROCKET)) as c:
            r = no_server_error(c.get("/coefficients/latest"))
            assert r.status_code == 404 and "no window fitted yet" in r.json()["detail"]
            assert get(c, "/coefficients").json()["count"] == 0
            r = no_server_error(c.get("/diagnosis"))
            assert r.status_code == 409 and "no window fitted yet" in r.json()["detail"]
            h = get(c, "/health").json()
            assert h["status"] == "ok" and h["source"]["state"] == "connected"
            assert get(c, "/ingest").json()["samples"]["last_t"] is None
    finally:
        line.close()


def test_the_summary_has_no_nan_and_keeps_everything_else():
    """JSON has no NaN: non-finite floats (plain or numpy) become null at any depth; other
    items, and numpy floats that are finite, are kept."""
    import numpy as np

    from service.result_model import finite

    doc = {"a": float("nan"), "b": [1.0, float("inf"), np.float64("nan"), (2, None, "x", np.float64(2.5))],
           "c": {"d": np.float64(3.0), "e": True, "f": -float("inf")}, "g": "text"}
    assert finite(doc) == {"a": None, "b": [1.0, None, None, [2, None, "x", 2.5]],
                           "c": {"d": 3.0, "e": True, "f": None}, "g": "text"}
