"""`pipeline serve` under hostile clients: fuzzed bodies, paths and queries (NaN, Infinity,
huge numbers, lone surrogates, control characters) on every endpoint; half-sent and
trickled requests; more connections than the cap, also under a low open-file limit;
foreign Host headers; a 1 MiB batch beside small requests; vectors scaled to the edges
of float64; a busy port; a store without its index. Every server is a real uvicorn on
127.0.0.1 started by the test and stopped by the PID it kept; every client is real
(httpx, or raw sockets for what httpx cannot send)."""
from __future__ import annotations

import json
import random
import shutil
import socket
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any
from urllib.parse import quote

import pytest

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")
httpx = pytest.importorskip("httpx")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from app.serve.connections import RESERVED_FDS  # noqa: E402
from models.store import load_embeddings  # noqa: E402
from tests.conftest import ROOT  # noqa: E402
from tests.support.fuzzing import WEIRD_VALUES  # noqa: E402
from tests.support.serve import HOST, Server, clean_env, free_port, make_kg, make_store, start_server  # noqa: E402
from tests.support.serve_contract import Contract, printable_strings, strict_json  # noqa: E402

GRAPH, ROBOCSE = "reference-graph", "reference-robocse"
#: Fuzzed requests per endpoint group in CI (derandomized: every run sends the same ones).
EXAMPLES = 150


class Raw(str):
    """A JSON token written as it is (NaN, Infinity, 1e999: no JSON encoder writes them all)."""


RAW_TOKENS = [Raw(t) for t in ("NaN", "-NaN", "Infinity", "-Infinity", "1e999", "-1e999", "1" + "0" * 400,
                               "1e-400", "-0", "1E+308", "0.1e-5000")]
HOSTILE_STRINGS = ["\ud800", "\udfff", "a\ud800b", "\udbff\udfff", "\x00", "\x1b[2J", "\u202e", "x" * 257, "", " ",
                   "Apple\n", "%00", "../../index.json", "\ufeff", "\U0001f600" * 70]
HOSTILE: list[Any] = [*WEIRD_VALUES, *RAW_TOKENS, *HOSTILE_STRINGS, [[[[[[[[[[[]]]]]]]]]]], {"\ud800": "\udfff"}]


def render(value: Any) -> bytes:
    """``value`` as JSON text with every :class:`Raw` token in place (lone surrogates as \\u escapes)."""
    tokens: list[str] = []

    def swap(v: Any) -> Any:
        if isinstance(v, Raw):
            tokens.append(str(v))
            return f"@@raw{len(tokens) - 1}@@"
        if isinstance(v, dict):
            return {(swap(k) if isinstance(k, Raw) else k): swap(x) for k, x in v.items()}
        if isinstance(v, list):
            return [swap(x) for x in v]
        return v

    text = json.dumps(swap(value), ensure_ascii=True, allow_nan=True)
    for i, token in enumerate(tokens):
        text = text.replace(f'"@@raw{i}@@"', token)
    return text.encode("ascii")


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [prefix]
    if isinstance(value, dict):
        for k, v in value.items():
            out += _paths(v, (*prefix, k))
    elif isinstance(value, list):
        for i, v in enumerate(value):
            out += _paths(v, (*prefix, i))
    return out


def _replace(value: Any, path: tuple[Any, ...], new: Any) -> Any:
    if not path:
        return new
    head, rest = path[0], path[1:]
    if isinstance(value, dict):
        return {k: (_replace(v, rest, new) if k == head else v) for k, v in value.items()}
    return [(_replace(v, rest, new) if i == head else v) for i, v in enumerate(value)]


@st.composite
def hostile_body(draw: st.DrawFn, base: dict[str, Any]) -> bytes:
    """``base`` with one to three parts replaced by hostile values, or keys added, or the whole
    thing wrapped; as JSON text (NaN, Infinity and lone surrogates included)."""
    body: Any = base
    for _ in range(draw(st.integers(1, 3))):
        how = draw(st.sampled_from(["replace", "replace", "add_key", "wrap"]))
        if how == "replace":
            body = _replace(body, draw(st.sampled_from(_paths(body))), draw(st.sampled_from(HOSTILE)))
        elif how == "add_key" and isinstance(body, dict):
            key = draw(st.sampled_from([s for s in HOSTILE_STRINGS if s] + ["model", "k", "vector", "queries"]))
            body = {**body, key: draw(st.sampled_from(HOSTILE))}
        elif how == "wrap":
            body = [body]
    return render(body)


def segment(value: Any) -> str:
    """A hostile value as one percent-encoded path segment or query value (lone surrogates
    as the bytes UTF-8 would give them: not valid UTF-8)."""
    text = str(value) if not isinstance(value, str) else value
    return quote(text.encode("utf-8", "surrogatepass"), safe="")


RAW_SEGMENTS = ["%ff", "%c0%af", "%ed%a0%80", "%00", "%2e%2e", "..%2f..", "%25", "%"]


@st.composite
def hostile_get(draw: st.DrawFn) -> str:
    """A GET of an endpoint whose path segments or query values are hostile."""
    pick = st.one_of(st.sampled_from(HOSTILE).map(segment), st.sampled_from(RAW_SEGMENTS),
                     st.sampled_from([GRAPH, "current", "latest", "Apple", "on", "train"]))
    which = draw(st.sampled_from(["entity", "kg_entity", "triples", "plain"]))
    if which == "entity":
        return f"/v1/models/{draw(pick)}/{draw(pick)}/entities/{draw(pick)}"
    if which == "kg_entity":
        return f"/v1/kg/entities/{draw(pick)}"
    if which == "triples":
        keys = draw(st.lists(st.sampled_from(["head", "relation", "tail", "split", "limit", "cursor", "x", "%ff"]),
                             min_size=1, max_size=4))
        return "/v1/kg/triples?" + "&".join(f"{k}={draw(pick)}" for k in keys)
    return draw(st.sampled_from(["/v1/models", "/readyz", "/healthz"])) + "?" + draw(pick)


# -- one server for the fuzzing and the functional checks ------------------------------
@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory, shared_data: Path, ithor_relations: Path) -> tuple[Path, Path]:
    root = tmp_path_factory.mktemp("hostile")
    return make_store(root / "store", shared_data), make_kg(root, ithor_relations)


@pytest.fixture(scope="module")
def contract(data: tuple[Path, Path]) -> Contract:
    from app.serve.app import ServeConfig, create_app

    store, kg = data
    return Contract.of(create_app(ServeConfig(store=store, kg=kg)))


@pytest.fixture(scope="module")
def server(data: tuple[Path, Path]) -> Iterator[Server]:
    store, kg = data
    s = start_server(store, kg, store.parent)
    yield s
    s.stop()


@pytest.fixture
def http(server: Server, contract: Contract) -> Iterator[httpx.Client]:
    with server.client(event_hooks={"response": [contract.check]}) as c:
        yield c


def _no_traceback(server: Server) -> None:
    log = server.log.read_text()
    assert "Traceback" not in log and "Exception in ASGI application" not in log, log[-3000:]


POST_BASES = [
    ("/v1/rank", {"model": GRAPH, "query": "Apple", "candidates": ["Fridge", "Sofa"]}),
    ("/v1/rank", {"model": ROBOCSE, "queries": [{"query": "Apple", "candidates": ["Bed"]}], "unknown_query": "tie"}),
    ("/v1/similar", {"model": GRAPH, "entity": "Fridge", "k": 3, "kind": "object"}),
    ("/v1/similar", {"model": GRAPH, "vector": [0.5] * 25, "k": 3}),
]


@pytest.mark.slow
def test_fuzzed_bodies_are_answered_never_500(server: Server, http: httpx.Client) -> None:
    statuses: dict[int, int] = {}

    @settings(max_examples=EXAMPLES * 2, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(st.sampled_from(range(len(POST_BASES))).flatmap(
        lambda i: st.tuples(st.just(POST_BASES[i][0]), hostile_body(POST_BASES[i][1]))))
    def one(case: tuple[str, bytes]) -> None:
        path, raw = case
        r = http.post(path, content=raw, headers={"content-type": "application/json"})
        assert r.status_code in (200, 404, 413, 422), (path, raw[:200], r.status_code, r.text[:300])
        statuses[r.status_code] = statuses.get(r.status_code, 0) + 1

    one()
    print(f"fuzzed bodies: {sorted(statuses.items())}")
    assert statuses.get(422, 0) > EXAMPLES // 2 and statuses.get(200, 0) > 0, statuses
    _no_traceback(server)


@pytest.mark.slow
def test_fuzzed_paths_and_queries_are_answered_never_500(server: Server, http: httpx.Client) -> None:
    statuses: dict[int, int] = {}

    @settings(max_examples=EXAMPLES * 2, deadline=None, derandomize=True, database=None,
              suppress_health_check=list(HealthCheck))
    @given(hostile_get())
    def one(url: str) -> None:
        r = http.get(url)
        assert r.status_code in (200, 404, 410, 422), (url, r.status_code, r.text[:300])
        statuses[r.status_code] = statuses.get(r.status_code, 0) + 1

    one()
    print(f"fuzzed paths and queries: {sorted(statuses.items())}")
    assert statuses.get(404, 0) > 10 and statuses.get(422, 0) > 10 and statuses.get(200, 0) > 0, statuses
    _no_traceback(server)


@pytest.mark.parametrize("path", ["/v1/similar", "/v1/rank"])
@pytest.mark.parametrize("raw", [
    b'{"model":"reference-graph","k":5,"vector":[NaN]}',
    b'{"model":"reference-graph","k":5,"vector":[Infinity]}',
    b'{"model":"reference-graph","k":5,"vector":[1e999]}',
    b'{"model":"reference-graph","k":NaN,"entity":"Apple"}',
    b'{"model":"reference-graph","k":1e999,"entity":"Apple"}',
    b'{"model":"reference-graph","query":"Apple","candidates":["Bed"],"x":-Infinity}',
    b'{"model":"reference-graph","k":5,"entity":"\\ud800"}',
    b'{"model":"reference-graph","query":"\\udfff","candidates":["Bed"]}',
    b'{"\\ud800":1,"model":"reference-graph"}',
    b'{"model":"reference-graph","query":"Apple","candidates":["Bed"],"\\u0007\\u001b[2J":1}',
])
def test_nan_infinity_and_surrogates_are_422_in_the_one_shape(http: httpx.Client, path: str, raw: bytes) -> None:
    r = http.post(path, content=raw, headers={"content-type": "application/json"})
    assert r.status_code == 422, r.text
    body = strict_json(r.content)
    assert body["code"] == "invalid_request" and body["errors"] and printable_strings(body)
    assert set(body) == {"detail", "code", "did_you_mean", "errors"}


def test_an_unprintable_name_comes_back_escaped(http: httpx.Client) -> None:
    r = http.post("/v1/rank", json={"model": "graph\x1b[2J\x00", "query": "Apple", "candidates": []})
    assert r.status_code == 404 and "\\x1b" in r.json()["detail"] and printable_strings(r.json())


@pytest.mark.parametrize("scale", [1.0, 1e160, 1e-200, 1e300, 1e-300])
def test_similar_by_vector_is_scale_free(http: httpx.Client, data: tuple[Path, Path], scale: float) -> None:
    table = load_embeddings(GRAPH, root=data[0])
    vec = table.vector("Fridge").astype(float)
    want = http.post("/v1/similar", json={"model": GRAPH, "vector": vec.tolist(), "k": 10}).json()["results"]
    got = http.post("/v1/similar", json={"model": GRAPH, "vector": (vec * scale).tolist(), "k": 10})
    assert got.status_code == 200, got.text
    results = got.json()["results"]
    assert [x["name"] for x in results] == [x["name"] for x in want] and results[0]["name"] == "Fridge"
    assert [x["score"] for x in results] == pytest.approx([x["score"] for x in want], abs=1e-12)
    assert results[0]["score"] == pytest.approx(1.0, abs=1e-6)


@pytest.mark.slow
def test_host_header_allow_list(server: Server, http: httpx.Client, data: tuple[Path, Path], tmp_path: Path) -> None:
    port = server.url.rsplit(":", 1)[1]
    for host in ("evil.example", f"evil.example:{port}", "attacker.test.", "127.0.0.1.evil.example", "0.0.0.0"):
        for path in ("/healthz", "/v1/models", "/docs"):
            r = http.get(path, headers={"Host": host})
            assert r.status_code == 400 and r.json()["code"] == "host_not_allowed", (host, path)
        r = http.post("/v1/rank", headers={"Host": host}, json={"model": GRAPH, "query": "Apple", "candidates": []})
        assert r.status_code == 400, host
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", "LOCALHOST", "127.0.0.2", f"[::1]:{port}", "localhost."):
        assert http.get("/v1/models", headers={"Host": host}).status_code == 200, host
    store, kg = data
    named = start_server(store, kg, tmp_path, "--allow-host", "embeddings.lab.test")
    try:
        with named.client() as c:
            assert c.get("/v1/models", headers={"Host": "embeddings.lab.test:80"}).status_code == 200
            assert c.get("/v1/models", headers={"Host": "other.lab.test"}).status_code == 400
    finally:
        named.stop()


@pytest.mark.slow
def test_a_large_batch_does_not_hold_small_requests(server: Server, data: tuple[Path, Path]) -> None:
    """A 1 MiB `/v1/rank` batch is answered on a worker thread: small requests sent while it
    runs are answered meanwhile, each in a fraction of the batch's time, not after it."""
    names = load_embeddings(GRAPH, root=data[0]).names
    rng = random.Random(0)
    queries: list[dict[str, Any]] = []
    while True:
        queries.append({"query": rng.choice(names), "candidates": [rng.choice(names) for _ in range(1024)]})
        raw = json.dumps({"model": GRAPH, "queries": queries, "unknown_query": "tie"}).encode()
        if len(raw) > (1 << 20) - 16_000:
            break
    assert len(raw) <= 1 << 20
    big_times: list[float] = []
    small_times: list[float] = []

    def big() -> None:
        with httpx.Client(base_url=server.url, timeout=120) as c:
            start = time.monotonic()
            while len(big_times) < 5 and (sum(big_times) < 1.5 or len(big_times) < 2):
                t0 = time.perf_counter()
                r = c.post("/v1/rank", content=raw, headers={"content-type": "application/json"})
                big_times.append(time.perf_counter() - t0)
                assert r.status_code == 200 and len(r.json()["results"]) == len(queries)
                if time.monotonic() - start > 60:
                    break

    small = {"model": GRAPH, "query": "Apple", "candidates": ["Fridge", "Sofa", "CounterTop"]}
    with httpx.Client(base_url=server.url, timeout=120) as c:
        c.post("/v1/rank", json=small)
        worker = threading.Thread(target=big)
        worker.start()
        time.sleep(0.05)
        while worker.is_alive():
            t0 = time.perf_counter()
            assert c.post("/v1/rank", json=small).status_code == 200
            small_times.append(time.perf_counter() - t0)
        worker.join()
    shortest = min(big_times)
    assert len(small_times) >= 5 * len(big_times), (len(small_times), big_times)
    assert statistics.median(small_times) < shortest / 5, (statistics.median(small_times), big_times)
    assert max(small_times) < shortest / 2, (max(small_times), big_times)


# -- connection limits -----------------------------------------------------------------
def _half_sent(port: int, n: int) -> list[socket.socket]:
    """``n`` connections, each with a request line and one header sent, never finished."""
    socks = []
    for _ in range(n):
        s = socket.create_connection((HOST, port), timeout=10)
        s.sendall(b"GET /v1/models HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        socks.append(s)
    return socks


def _answer(s: socket.socket, within: float) -> bytes:
    """What the server sends before it closes ``s`` (within ``within`` seconds)."""
    s.settimeout(within)
    got = b""
    try:
        while chunk := s.recv(4096):
            got += chunk
    except (TimeoutError, ConnectionResetError):
        pass
    return got


def _open_fds(pid: int) -> int:
    return len(list(Path(f"/proc/{pid}/fd").iterdir()))


@pytest.fixture
def token_file(tmp_path: Path) -> tuple[Path, str]:
    token = "a-token-of-twenty-four-c"
    path = tmp_path / "token"
    path.write_text(token + "\n")
    path.chmod(0o600)
    return path, token


@pytest.mark.slow
def test_half_sent_requests_are_cut_and_connections_capped(data: tuple[Path, Path], tmp_path: Path,
                                                            token_file: tuple[Path, str]) -> None:
    store, kg = data
    cap, timeout = 24, 1.0
    server = start_server(store, kg, tmp_path, "--read-timeout", str(timeout), "--max-connections", str(cap),
                          "--token-file", str(token_file[0]))
    port = int(server.url.rsplit(":", 1)[1])
    try:
        t0 = time.monotonic()
        socks = _half_sent(port, cap + 16)  # no token, no end of headers: held by nobody's rules but the server's
        time.sleep(0.3)  # every connection accepted, none cut yet
        fds = _open_fds(server.pid)
        answers = [_answer(s, timeout + 4) for s in socks]
        elapsed = time.monotonic() - t0
        for s in socks:
            s.close()
        busy = [a for a in answers if a.startswith(b"HTTP/1.1 503")]
        late = [a for a in answers if a.startswith(b"HTTP/1.1 408")]
        print(f"cap {cap}, {len(socks)} half-sent: {len(busy)} refused (503), {len(late)} cut (408) "
              f"in {elapsed:.1f} s; {fds} descriptors open")
        assert len(busy) >= 16 - 1 and len(busy) + len(late) == len(socks), [a[:40] for a in answers]
        assert b"too_many_connections" in busy[0] and b"request_timeout" in late[0]
        assert elapsed < timeout + 4 and fds <= cap + RESERVED_FDS
        # A trickle of header bytes does not keep a connection: the deadline counts from its first byte.
        trickle = socket.create_connection((HOST, port), timeout=10)
        start = time.monotonic()
        cut = None
        try:
            for byte in b"GET /v1/models HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"x" * 200:
                trickle.sendall(bytes([byte]))
                time.sleep(0.05)
                if time.monotonic() - start > timeout + 4:
                    break
        except (BrokenPipeError, ConnectionResetError):
            cut = time.monotonic() - start
        trickle.close()
        assert cut is not None and cut < timeout + 2, cut
        # Once they are gone the service answers as before.
        with server.client() as c:
            assert c.get("/v1/models", headers={"Authorization": f"Bearer {token_file[1]}"}).status_code == 200
            body = {"model": GRAPH, "query": "Apple", "candidates": ["Bed"]}
            slow_body = socket.create_connection((HOST, port), timeout=10)  # headers whole, the body never
            raw = json.dumps(body).encode()
            slow_body.sendall(b"POST /v1/rank HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                              b"Authorization: Bearer " + token_file[1].encode() + b"\r\n"
                              b"Content-Length: " + str(len(raw)).encode() + b"\r\n\r\n" + raw[:10])
            assert _answer(slow_body, timeout + 4).startswith(b"HTTP/1.1 408")
            slow_body.close()
            assert c.post("/v1/rank", json=body, headers={"Authorization": f"Bearer {token_file[1]}"}
                          ).status_code == 200
        assert server.proc.poll() is None
        _no_traceback(server)
    finally:
        server.stop()


@pytest.mark.slow
def test_idle_connections_cannot_take_the_file_descriptors(data: tuple[Path, Path], tmp_path: Path,
                                                           token_file: tuple[Path, str]) -> None:
    """Under `ulimit -n 128`, 200 idle unauthenticated connections: the cap (held below the
    limit) refuses the excess, the deadline closes the rest, then a real client is served."""
    store, kg = data
    server = start_server(store, kg, tmp_path, "--read-timeout", "1", "--token-file", str(token_file[0]),
                          open_files=128)
    port = int(server.url.rsplit(":", 1)[1])
    try:
        socks = _half_sent(port, 200)
        answers = [_answer(s, 5) for s in socks]
        for s in socks:
            s.close()
        busy = sum(a.startswith(b"HTTP/1.1 503") for a in answers)
        late = sum(a.startswith(b"HTTP/1.1 408") for a in answers)
        print(f"ulimit -n 128, 200 idle: {busy} refused (503), {late} cut (408)")
        assert busy >= 200 - (128 - RESERVED_FDS) and busy + late == 200, (busy, late)
        with server.client() as c:
            r = c.get("/v1/models", headers={"Authorization": f"Bearer {token_file[1]}"})
            assert r.status_code == 200
        log = server.log.read_text()
        assert "lowered to 64" in log and "Too many open files" not in log, log[-2000:]
        _no_traceback(server)
    finally:
        server.stop()


# -- start-up and the store -------------------------------------------------------------
def test_a_busy_port_fails_before_anything_says_serving(data: tuple[Path, Path], tmp_path: Path) -> None:
    store, _ = data
    port = free_port()
    with socket.socket() as taken:
        taken.bind((HOST, port))
        taken.listen()
        run = subprocess.run([sys.executable, "-m", "pipeline", "--project", str(ROOT), "serve", "--port", str(port),
                              "--store", str(store)], cwd=tmp_path, env=clean_env(), capture_output=True, text=True,
                             timeout=60)
    out = run.stdout + run.stderr
    assert run.returncode == 1, out
    assert f"cannot listen on {HOST}:{port}" in run.stderr and "--port" in run.stderr
    assert "serving" not in out and "startup complete" not in out.lower() and "Traceback" not in out


def test_a_store_without_its_index_is_503_naming_no_absolute_path(data: tuple[Path, Path], tmp_path: Path) -> None:
    store = tmp_path / "store"
    shutil.copytree(data[0], store)
    (store / "index.json").unlink()
    server = start_server(store, None, tmp_path)
    try:
        with server.client() as c:
            for path in ("/v1/models", "/readyz"):
                r = c.get(path)
                assert r.status_code == 503, r.text
            models = c.get("/v1/models").json()
            assert models["code"] == "store_unavailable"
            assert "index.json is missing but the store folder holds version folders" in models["detail"]
            for text in (models["detail"], c.get("/readyz").json()["store"]):
                assert str(tmp_path) not in text and str(store.resolve()) not in text, text
    finally:
        server.stop()
