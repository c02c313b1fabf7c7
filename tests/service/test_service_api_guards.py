"""The REST API holds on a real uvicorn (127.0.0.1, ephemeral port): malformed bodies, the Host
header, body and header sizes, the token on the reads, paging, clients that disconnect."""

from __future__ import annotations

import logging
import socket
import time

import pytest
from service_support import NOISE, get, parse_sse, serving, windows_done, write_flight

from service.api.guards import HostCheck, allowed_hosts
from service.settings import Settings

TOKEN = "s3cret"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
WINDOWS = 281          # 0.2 s windows every 10 ms over 3 s


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    path = tmp_path_factory.mktemp("guards") / "flight.mcap"
    write_flight(path, duration=3.0, noise=NOISE, seed=9)
    settings = Settings(replay=str(path), speed=0, effects=("trim",), window=0.2, step=0.01, token=TOKEN)
    with serving(settings) as c:
        windows_done(c, expected=WINDOWS)
        yield c


def raw_request(port: int, head: bytes, body: bytes = b"", timeout: float = 5.0) -> bytes:
    """Send bytes on a fresh connection; what came back before the server closed or went quiet."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(head + body)
        out = b""
        try:
            while True:
                head, sep, rest = out.partition(b"\r\n\r\n")
                if sep:
                    length = next((int(line.split(b":")[1]) for line in head.split(b"\r\n")
                                   if line.lower().startswith(b"content-length:")), 0)
                    if len(rest) >= length:
                        break
                chunk = s.recv(65536)
                if not chunk:
                    break
                out += chunk
        except socket.timeout:
            pass
        return out


@pytest.mark.parametrize("body", [
    b'{"effect": NaN}', b'{"effect": Infinity}', b'{"effect": -Infinity}', b'{"effect": [1e999]}',
    b'{"effect": "\\ud800"}', b'{"effect": "\\udfff x"}', b'{"\\ud800": 1}', b'{"effect": "a", "\\ud800": NaN}',
    b'"\xed\xa0\x80"', b'{"effect": "\xff"}', b"\xff\xfe\x00", b'{"effect": null}', b'{"effect": 3}',
    b'{"effect": true}', b'{"effect": {"name": "trim"}}', b'{"effect": ["trim"]}', b"[]", b"3", b'"trim"',
    b"null", b"{not json", b"", b"[" * 2000 + b"]" * 2000, b'{"effect": 1' + b"0" * 3000 + b"}",
])
def test_every_malformed_model_request_is_a_422_with_a_reason(client, body):
    r = client.post("/model/effects", content=body, headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 422, (body[:40], r.status_code, r.text[:300])
    detail = r.json()["detail"]                          # valid JSON whatever the body held
    assert detail and (isinstance(detail, str) or all("msg" in d for d in detail))
    assert get(client, "/model").json()["effects"] == ["trim"]


def test_the_host_header_must_name_this_service(client):
    port = client.base_url.port
    for host in ("evil.example", "evil.example:80", f"attacker.test:{port}", "127.0.0.1.nip.io"):
        r = client.get("/health", headers={"Host": host})
        assert r.status_code == 400 and "--allowed-host" in r.json()["detail"], (host, r.text)
    for host in (f"127.0.0.1:{port}", "127.0.0.1", f"localhost:{port}", "LOCALHOST", f"[::1]:{port}"):
        assert client.get("/health", headers={"Host": host}).status_code == 200, host
    reply = raw_request(port, b"GET /health HTTP/1.0\r\n\r\n")   # no Host header at all
    assert reply.startswith(b"HTTP/1.1 400")


def test_allowed_hosts_follow_the_listening_address():
    check = HostCheck(None, allowed_hosts("127.0.0.1"))
    assert check.accepts("localhost:8000") and check.accepts("[::1]:8000") and not check.accepts("rebind.example")
    check = HostCheck(None, allowed_hosts("127.0.0.1", ["flight-pc.lan"]))
    assert check.accepts("flight-pc.lan:8000") and not check.accepts("rebind.example")
    check = HostCheck(None, allowed_hosts("0.0.0.0"))           # every address: any IP literal, not any name
    assert check.accepts("192.168.1.20:8000") and check.accepts("[fe80::1]:8000") and check.accepts("localhost")
    assert not check.accepts("rebind.example:8000")
    check = HostCheck(None, allowed_hosts("192.168.1.20"))
    assert check.accepts("192.168.1.20") and not check.accepts("localhost") and not check.accepts("10.0.0.1")
    assert allowed_hosts("127.0.0.1", ["*"]) is None


def test_an_allowed_host_option_is_accepted(tmp_path):
    path = tmp_path / "f.mcap"
    write_flight(path, duration=0.6, noise=NOISE)
    with serving(Settings(replay=str(path), speed=0, allowed_hosts=("flight-pc.lan",))) as c:
        assert c.get("/health", headers={"Host": "flight-pc.lan:8000"}).status_code == 200
        assert c.get("/health", headers={"Host": "other.lan"}).status_code == 400


def test_a_large_body_is_refused_before_it_is_read(client):
    port = client.base_url.port
    # only the head is sent: a server that waited for the megabyte would not answer
    reply = raw_request(port, b"POST /model/effects HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                              b"Authorization: Bearer " + TOKEN.encode() + b"\r\nContent-Length: 1000000\r\n\r\n")
    assert reply.startswith(b"HTTP/1.1 413"), reply[:200]
    assert b"larger than 4096 bytes" in reply
    # unauthenticated too: the size is checked before anything else reads the body
    reply = raw_request(port, b"POST /model/effects HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Length: 5000\r\n\r\n")
    assert reply.startswith(b"HTTP/1.1 413")
    # a chunked body is cut off as soon as it passes the limit
    chunk = b"1000\r\n" + b" " * 4096 + b"\r\n"
    reply = raw_request(port, b"POST /model/effects HTTP/1.1\r\nHost: 127.0.0.1\r\nTransfer-Encoding: chunked\r\n"
                              b"Content-Type: application/json\r\n\r\n", chunk * 2)
    assert reply.startswith(b"HTTP/1.1 413"), reply[:200]
    r = client.post("/model/effects", content=b'{"effect": "trim"' + b" " * 4000 + b"}",
                    headers={**AUTH, "content-type": "application/json"})
    assert r.status_code == 409                              # under the limit: read and answered as usual


def test_an_oversized_authorization_header_gets_431_not_a_reset(client):
    r = client.get("/health", headers={"Authorization": "Bearer " + "x" * 200_000})
    assert r.status_code == 431 and "larger than this service takes" in r.text
    assert get(client, "/health").status_code == 200        # the server is fine
    r = client.post("/model/effects", json={"effect": "gyro_bias"}, headers={"Authorization": "Bearer " + "x" * 10_000})
    assert r.status_code == 401                              # within the limit: just a wrong token


def test_diagnosis_needs_the_token_like_the_model_changes(client):
    for headers in ({}, {"Authorization": "Bearer wrong"}):
        r = client.get("/diagnosis", headers=headers)
        assert r.status_code == 401 and "GET /diagnosis needs the header" in r.json()["detail"]
    doc = get(client, "/openapi.json").json()
    assert doc["paths"]["/diagnosis"]["get"]["security"] == [{"HTTPBearer": []}]
    assert "security" not in doc["paths"]["/health"]["get"]


def test_token_reads_protects_every_endpoint_but_the_documentation(tmp_path):
    path = tmp_path / "f.mcap"
    write_flight(path, duration=0.6, noise=NOISE)
    with serving(Settings(replay=str(path), speed=0, token=TOKEN, token_reads=True)) as c:
        windows_done_with = dict(headers=AUTH)
        for p in ("/health", "/ingest", "/coefficients", "/coefficients/latest", "/model", "/stream", "/diagnosis"):
            r = c.get(p)
            assert r.status_code == 401, (p, r.status_code)
        assert c.get("/health", **windows_done_with).status_code == 200
        assert c.get("/docs").status_code == 200 and c.get("/openapi.json").status_code == 200
    with pytest.raises(Exception, match="give --token T too"):
        Settings(replay=str(path), token_reads=True)


def test_the_history_pages_forwards_with_a_cursor(client):
    everything = get(client, "/coefficients").json()
    assert everything["count"] == WINDOWS and everything["more"] is False
    indexes = [w["index"] for w in everything["windows"]]
    assert indexes == sorted(indexes)
    since = everything["windows"][100]["t_end"]
    page = get(client, "/coefficients", params={"since": since, "limit": 50}).json()
    assert [w["index"] for w in page["windows"]] == indexes[101:151]     # oldest first after since
    assert page["more"] and page["next_after"] == indexes[150]
    seen, after = [], None
    while True:
        params = {"limit": 64} if after is None else {"limit": 64, "after": after}
        page = get(client, "/coefficients", params=params).json()
        seen += [w["index"] for w in page["windows"]]
        after = page["next_after"]
        if not page["more"]:
            break
    assert seen == indexes
    last = get(client, "/coefficients", params={"after": after}).json()
    assert last["count"] == 0 and last["next_after"] == after and not last["more"]


def test_a_history_page_says_what_the_service_no_longer_holds(tmp_path):
    path = tmp_path / "flight.mcap"
    write_flight(path, duration=1.0, noise=NOISE, seed=3)
    with serving(Settings(replay=str(path), speed=0, effects=("trim",), window=0.2, step=0.1, history=3)) as c:
        windows_done(c, 9)                                                   # 0.2 s windows every 0.1 s of 1 s
        everything = get(c, "/coefficients").json()
        fitted = get(c, "/ingest").json()["windows"]["fitted"]
        assert fitted == 9 and everything["count"] == 3                      # the newest 3 held
        assert everything["first_held"] == fitted - 3 and everything["missed"] == fitted - 3
        assert [w["index"] for w in everything["windows"]] == list(range(fitted - 3, fitted))
        page = get(c, "/coefficients", params={"after": 0}).json()            # a client that saw index 0 only
        assert page["missed"] == fitted - 4 and page["windows"][0]["index"] == fitted - 3
        page = get(c, "/coefficients", params={"after": fitted - 3}).json()   # one that kept up
        assert page["missed"] == 0 and page["count"] == 2
        assert get(c, "/coefficients", params={"since": 0.0}).json()["missed"] is None


class Records(logging.Handler):
    def __init__(self):
        super().__init__(logging.DEBUG)
        self.records = []

    def emit(self, record):
        self.records.append(record)


def test_stream_clients_that_disconnect_cost_no_traceback(client):
    """100 clients ask for the whole history (281 events, about a megabyte), read a little and
    close: a client gone while events flow (FastAPI's own machinery logged a BrokenResourceError
    traceback for each, 100 of 100 here) costs nothing in the log."""
    records = Records()
    loggers = [logging.getLogger(n) for n in ("uvicorn.error", "asyncio")]
    for lg in loggers:
        lg.addHandler(records)
    try:
        port = client.base_url.port
        for _ in range(100):
            with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
                s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)      # a slow reader: buffers fill
                s.sendall(b"GET /stream?since=-1 HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
                assert s.recv(100).startswith(b"HTTP/1.1 200")
                time.sleep(0.02)
        time.sleep(1.0)
    finally:
        for lg in loggers:
            lg.removeHandler(records)
    assert [r for r in records.records if r.exc_info] == []
    assert len(records.records) <= 100, [r.getMessage() for r in records.records[:5]]
    # the stream still serves a client that stays
    with client.stream("GET", "/stream", params={"since": -1}) as r:
        text = ""
        for chunk in r.iter_text():
            text += chunk
            if len(parse_sse(text)) >= 5:
                break
    assert [int(e["id"]) for e in parse_sse(text)[:5]] == list(range(5))


def test_the_stream_is_documented_as_server_sent_events(client):
    doc = get(client, "/openapi.json").json()
    assert "text/event-stream" in doc["paths"]["/stream"]["get"]["responses"]["200"]["content"]
    assert client.get("/stream", params={"since": "nan"}).status_code == 422
