"""`pipeline serve` end to end: a real uvicorn server in a subprocess on a free loopback
port (started by the test, ended by the PID it kept), asked with a real HTTP client
(httpx), serving a store of the paper's released vectors (imported with the real
importer) and the KG the real build_kg stage makes from the 120 iTHOR scenes."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

pytest.importorskip("fastapi")
pytest.importorskip("uvicorn")
httpx = pytest.importorskip("httpx")

from app.serve.client import EmbeddingClient, ServiceError  # noqa: E402
from app.serve.rank import rank_candidates  # noqa: E402
from models.store import load_embeddings  # noqa: E402
from tests.conftest import ROOT  # noqa: E402
from tests.support.serve import Server, clean_env, make_kg, make_store, start_server  # noqa: E402
from tests.support.serve_contract import Contract  # noqa: E402

GRAPH, ROBOCSE = "reference-graph", "reference-robocse"


@dataclass(frozen=True)
class Data:
    root: Path
    store: Path
    kg: Path


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory, shared_data: Path, ithor_relations: Path) -> Data:
    root = tmp_path_factory.mktemp("serve")
    return Data(root, make_store(root / "store", shared_data), make_kg(root, ithor_relations))


@pytest.fixture(scope="module")
def server(data: Data) -> Iterator[Server]:
    s = start_server(data.store, data.kg, data.root)
    yield s
    s.stop()


@pytest.fixture(scope="module")
def contract(data: Data) -> Contract:
    from app.serve.app import ServeConfig, create_app

    return Contract.of(create_app(ServeConfig(store=data.store, kg=data.kg)))


@pytest.fixture
def http(server: Server, contract: Contract) -> Iterator[httpx.Client]:
    """A client whose every answer is checked against the OpenAPI document (status declared, body of its model)."""
    with server.client(event_hooks={"response": [contract.check]}) as c:
        yield c


def test_health_readiness_and_openapi(http: httpx.Client, data: Data) -> None:
    assert http.get("/healthz").json() == {"status": "ok"}
    ready = http.get("/readyz")
    assert ready.status_code == 200 and ready.json()["ready"] is True
    assert set(ready.json()["models"]) == {GRAPH, ROBOCSE} and ready.json()["kg"]["status"] == "ok"
    spec = http.get("/openapi.json").json()
    assert set(spec["paths"]) >= {"/v1/models", "/v1/models/{model}/{version}/entities/{entity}", "/v1/similar",
                                  "/v1/rank", "/v1/kg/entities/{entity}", "/v1/kg/triples", "/healthz", "/readyz"}
    assert "RankRequest" in spec["components"]["schemas"]
    error = "#/components/schemas/ErrorBody"
    declared = {(path, method): op["responses"] for path, ops in spec["paths"].items() for method, op in ops.items()}
    for (path, method), responses in declared.items():
        assert "application/json" in responses["200"]["content"], (path, method)
        assert responses["200"]["content"]["application/json"]["schema"], (path, method)  # a typed answer
        for status, answer in responses.items():
            if status.startswith(("4", "5")) and path != "/readyz":
                assert answer["content"]["application/json"]["schema"] == {"$ref": error}, (path, status)
    # the statuses each route can answer, every one declared
    want = {("/v1/models/{model}/{version}/entities/{entity}", "get"): {"200", "304", "400", "401", "404", "422",
                                                                         "503"},
            ("/v1/similar", "post"): {"200", "400", "401", "404", "413", "422", "503"},
            ("/v1/rank", "post"): {"200", "400", "401", "404", "413", "422", "503"},
            ("/v1/kg/triples", "get"): {"200", "400", "401", "404", "410", "422", "503"},
            ("/v1/kg/entities/{entity}", "get"): {"200", "400", "401", "404", "422", "503"},
            ("/v1/models", "get"): {"200", "400", "401", "503"}, ("/readyz", "get"): {"200", "400", "401", "503"}}
    for key, statuses in want.items():
        assert set(declared[key]) == statuses, key
    assert "HTTPValidationError" not in spec["components"]["schemas"]  # one error shape, not FastAPI's too
    rank_answers = spec["paths"]["/v1/rank"]["post"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert {r["$ref"].rsplit("/", 1)[1] for r in rank_answers["anyOf"]} == {"RankAnswer", "RankBatchAnswer"}
    # Swagger UI from the service itself: every script and stylesheet the page loads is local and answers
    docs = http.get("/docs")
    assert docs.status_code == 200 and "swagger" in docs.text.lower()
    import re

    assets = re.findall(r"""(?:src|href)=["']([^"']+)["']""", docs.text)
    assert any(a.endswith(".js") for a in assets) and any(a.endswith(".css") for a in assets)
    for asset in assets:
        assert asset.startswith("/"), f"/docs loads {asset} from elsewhere"
        assert http.get(asset).status_code == 200, asset
    assert "cdn" not in docs.text.lower()


def test_models_lists_versions_current_latest_and_provenance(http: httpx.Client, data: Data) -> None:
    got = {m["model"]: m for m in http.get("/v1/models").json()["models"]}
    assert set(got) == {GRAPH, ROBOCSE}
    for model in (GRAPH, ROBOCSE):
        table = load_embeddings(model, root=data.store)
        m = got[model]
        assert m["current"] == m["latest"] == table.version
        (v,) = m["versions"]
        assert (v["version"], v["dim"], v["entities"]) == (table.version, table.dim, len(table))
        assert {"input_hash", "code_hash", "params", "source", "origin", "seq"} <= set(v)
        assert v["source"] and v["code_hash"] is None  # an import: no code of ours made it


def test_one_vector_with_etag_and_cache_headers(http: httpx.Client, data: Data) -> None:
    table = load_embeddings(GRAPH, root=data.store)
    r = http.get(f"/v1/models/{GRAPH}/current/entities/credit card")
    assert r.status_code == 200
    body = r.json()
    assert body["version"] == table.version and body["rows"] == ["creditcard.o"] and body["kind"] == "object"
    assert np.array_equal(np.asarray(body["vector"], dtype=np.float32), table.vector("CreditCard"))
    assert r.headers["etag"] == f'"{table.version}"' and r.headers["cache-control"] == "no-cache"
    concrete = http.get(f"/v1/models/{GRAPH}/{table.version}/entities/CreditCard")
    assert "immutable" in concrete.headers["cache-control"] and concrete.headers["etag"] == r.headers["etag"]
    prefix = http.get(f"/v1/models/{GRAPH}/{table.version[:6]}/entities/CreditCard")
    assert prefix.status_code == 200 and prefix.headers["cache-control"] == "no-cache"
    again = http.get(f"/v1/models/{GRAPH}/{table.version}/entities/CreditCard",
                     headers={"If-None-Match": r.headers["etag"]})
    assert again.status_code == 304 and again.content == b"" and again.headers["etag"] == r.headers["etag"]
    stale = http.get(f"/v1/models/{GRAPH}/latest/entities/CreditCard", headers={"If-None-Match": '"0000000000000000"'})
    assert stale.status_code == 200
    # An alias group of a RoboCSE table: `Bed` is bed.o and bed.l, the vector is the .o row.
    bed = http.get(f"/v1/models/{ROBOCSE}/latest/entities/Bed").json()
    assert sorted(bed["rows"]) == ["bed.l", "bed.o"]
    assert np.array_equal(np.asarray(bed["vector"], dtype=np.float32),
                          load_embeddings(ROBOCSE, root=data.store).vector("bed.o"))


@pytest.mark.parametrize(("path", "code", "hint"), [
    ("/v1/models/reference-grap/current/entities/Apple", "unknown_model", GRAPH),
    (f"/v1/models/{GRAPH}/current/entities/Aple", "unknown_entity", "Apple"),
    (f"/v1/models/{GRAPH}/ffffffffffff/entities/Apple", "unknown_version", None),
    (f"/v1/models/{GRAPH}/currnt/entities/Apple", "unknown_version", "current"),
    # Names that would climb out of the store if they were joined into a path: looked up, not found.
    ("/v1/models/%2E%2E/%2E%2E/entities/index.json", "unknown_model", None),
    (f"/v1/models/{GRAPH}/%2E%2E/entities/index.json", "unknown_version", None),
    (f"/v1/models/{GRAPH}/current/entities/%2E%2E", "unknown_entity", None),
    ("/v1/models/..%2F..%2Fetc/current/entities/passwd", "not_found", None),  # a slash: no route at all
    (f"/v1/models/{GRAPH}/current/entities/..%2F..%2Findex.json", "not_found", None),
])
def test_unknown_names_are_404_with_did_you_mean(http: httpx.Client, path: str, code: str | None,
                                                 hint: str | None) -> None:
    r = http.get(path)
    assert r.status_code == 404, r.text
    body = r.json()
    assert body.get("code") == code and body["detail"]
    if hint is not None:
        assert hint in body["did_you_mean"] and "did you mean" in body["detail"]


def test_too_long_names_and_bad_paths_are_refused(http: httpx.Client) -> None:
    assert http.get(f"/v1/models/{GRAPH}/current/entities/{'A' * 257}").status_code == 422
    assert http.get(f"/v1/models/{GRAPH}/current/entities/{'A' * 256}").status_code == 404
    assert http.get(f"/v1/kg/entities/{'A' * 257}").status_code == 422
    assert http.get("/v1/nothing").status_code == 404


def test_similar_by_entity_and_by_vector(http: httpx.Client, data: Data) -> None:
    table = load_embeddings(ROBOCSE, root=data.store)
    r = http.post("/v1/similar", json={"model": ROBOCSE, "entity": "fridge", "k": 5, "kind": "object"})
    assert r.status_code == 200, r.text
    want = table.neighbours("fridge", 5, kind="object")
    assert [(x["rank"], x["name"], x["score"], x["z"]) for x in r.json()["results"]] == \
        [(n.rank, n.name, n.cosine, n.z) for n in want]
    vec = load_embeddings(GRAPH, root=data.store).vector("Fridge").tolist()
    by_vector = http.post("/v1/similar", json={"model": GRAPH, "vector": vec, "k": 3}).json()["results"]
    assert by_vector[0]["name"] == "Fridge" and by_vector[0]["score"] == pytest.approx(1.0, abs=1e-6)
    graph = load_embeddings(GRAPH, root=data.store)
    assert [x["name"] for x in by_vector[1:]] == [n for n, _ in graph.most_similar("Fridge", 2)]


@pytest.mark.parametrize(("body", "status", "code"), [
    ({"model": GRAPH, "entity": "Fridge", "k": 172}, 422, "k_too_large"),
    ({"model": GRAPH, "entity": "Fridge", "k": 0}, 422, None),
    ({"model": GRAPH, "entity": "Fridge", "vector": [0.0] * 25}, 422, None),
    ({"model": GRAPH}, 422, None),
    ({"model": GRAPH, "vector": [1.0] * 24}, 422, "wrong_dim"),
    ({"model": GRAPH, "vector": [0.0] * 25}, 422, "zero_vector"),
    ({"model": GRAPH, "entity": "Fridge", "kind": "objekt"}, 422, "unknown_kind"),
    ({"model": GRAPH, "entity": "Fridg"}, 404, "unknown_entity"),
    ({"model": GRAPH, "entity": "Fridge", "extra": 1}, 422, None),
])
def test_similar_refusals(http: httpx.Client, body: dict, status: int, code: str | None) -> None:
    r = http.post("/v1/similar", json=body)
    assert r.status_code == status, r.text
    if code is not None:
        assert r.json()["code"] == code


def test_rank_is_the_policy_rule(http: httpx.Client, data: Data) -> None:
    table = load_embeddings(GRAPH, root=data.store)
    cands = ["Sofa", "Fridge", "CounterTop", "NoSuchThing", "Fridge", "credit card", "Bowl"]
    r = http.post("/v1/rank", json={"model": GRAPH, "query": "Apple", "candidates": cands})
    assert r.status_code == 200, r.text
    body = r.json()
    want = rank_candidates(table, "Apple", cands)
    assert body["version"] == table.version and body["choice"] == want.choice == want.order[0]
    assert [x["index"] for x in body["ranked"]] == want.order
    assert [x["rank"] for x in body["ranked"]] == [want.ranks[i] + 1 for i in want.order]  # 1-based on the wire
    sims = table.similarity_to_many("Apple", cands)
    for x in body["ranked"]:
        assert x["candidate"] == cands[x["index"]]
        if np.isnan(sims[x["index"]]):
            assert x["score"] is None
        else:
            assert x["score"] == float(sims[x["index"]])
    # The name the model lacks ranks last; the two Fridges tie and keep the order sent.
    assert body["ranked"][-1]["candidate"] == "NoSuchThing" and body["ranked"][-1]["score"] is None
    fridges = [x for x in body["ranked"] if x["candidate"] == "Fridge"]
    assert fridges[0]["rank"] == fridges[1]["rank"] and [f["index"] for f in fridges] == [1, 4]


def test_rank_batch_unknown_query_and_limits(http: httpx.Client, data: Data) -> None:
    batch = http.post("/v1/rank", json={"model": ROBOCSE, "queries": [
        {"query": "Apple", "candidates": ["Bed", "Fridge"]}, {"query": "Pillow", "candidates": ["Bed", "Fridge"]}]})
    assert batch.status_code == 200, batch.text
    results = batch.json()["results"]
    assert [x["query"] for x in results] == ["Apple", "Pillow"] and results[1]["ranked"][0]["candidate"] == "Bed"
    missing = http.post("/v1/rank", json={"model": GRAPH, "query": "Aple", "candidates": ["Bed"]})
    assert missing.status_code == 404 and "Apple" in missing.json()["did_you_mean"]
    tie = http.post("/v1/rank", json={"model": GRAPH, "query": "Aple", "candidates": ["Bed", "Sofa", "Bed"],
                                      "unknown_query": "tie"}).json()
    assert tie["query_known"] is False and tie["choice"] == 0
    assert [x["rank"] for x in tie["ranked"]] == [1, 1, 1] and [x["index"] for x in tie["ranked"]] == [0, 1, 2]
    assert http.post("/v1/rank", json={"model": GRAPH, "query": "Apple", "candidates": []}).json()["choice"] is None
    too_many = http.post("/v1/rank", json={"model": GRAPH, "query": "Apple", "candidates": ["Bed"] * 1025})
    assert too_many.status_code == 422
    assert http.post("/v1/rank", json={"model": GRAPH, "query": "Apple", "candidates": ["Bed"] * 1024}).status_code \
        == 200
    assert http.post("/v1/rank", json={"model": GRAPH, "query": "Apple", "candidates": ["B" * 257]}).status_code == 422
    assert http.post("/v1/rank", json={"model": GRAPH, "query": "A" * 257, "candidates": ["Bed"]}).status_code == 422
    both = {"model": GRAPH, "query": "Apple", "candidates": ["Bed"], "queries": [{"query": "Apple", "candidates": []}]}
    assert http.post("/v1/rank", json=both).status_code == 422
    assert http.post("/v1/rank", json={"model": "nope", "query": "Apple", "candidates": ["Bed"]}).status_code == 404


@pytest.mark.parametrize("path", ["/v1/rank", "/v1/similar"])
def test_bad_json_is_422_and_big_bodies_413(http: httpx.Client, path: str) -> None:
    for raw in (b'{"model": "x"', b"[1, 2]", b"not json", b""):
        r = http.post(path, content=raw, headers={"content-type": "application/json"})
        assert r.status_code == 422, (raw, r.text)
        body = r.json()
        assert body["code"] == "invalid_request" and isinstance(body["detail"], str) and body["errors"]
    big = json.dumps({"model": GRAPH, "query": "Apple", "candidates": ["x" * 200] * 6000}).encode()
    assert len(big) > 1 << 20
    assert http.post(path, content=big, headers={"content-type": "application/json"}).status_code == 413

    def chunks() -> Iterator[bytes]:  # no Content-Length: the limit counts what arrives
        for i in range(0, len(big), 1 << 16):
            yield big[i:i + (1 << 16)]

    assert http.post(path, content=chunks(), headers={"content-type": "application/json"}).status_code == 413


def test_kg_entity_groups_triples_by_relation(http: httpx.Client, data: Data) -> None:
    triples = pd.read_parquet(data.kg / "triples.parquet")
    r = http.get("/v1/kg/entities/dining table")
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["entity"] == "DiningTable" and body["kind"] == "object"
    on_table = triples[(triples["tail"] == "DiningTable") & (triples["relation"] == "on")]
    got = body["incoming"]["on"]
    assert sorted(x["head"] for x in got) == sorted(on_table["head"])
    assert [x["weight"] for x in got] == sorted((x["weight"] for x in got), reverse=True)
    row = on_table.set_index("head").loc[got[0]["head"]]
    assert (got[0]["weight"], got[0]["support"], got[0]["split"]) == (row.weight, row.support, row.split)
    out = triples[triples["head"] == "DiningTable"]
    assert set(body["outgoing"]) == set(out.relation)
    assert sum(len(v) for v in body["outgoing"].values()) == len(out)
    missing = http.get("/v1/kg/entities/DiningTabel")
    assert missing.status_code == 404 and "DiningTable" in missing.json()["did_you_mean"]


def test_kg_triples_filters_and_cursor_paging(http: httpx.Client, data: Data) -> None:
    triples = pd.read_parquet(data.kg / "triples.parquet")
    want = triples[(triples["relation"] == "on") & (triples.split == "train")]
    seen: list[tuple[str, str, str]] = []
    cursor = None
    pages = 0
    while True:
        params = {"relation": "on", "split": "train", "limit": 50, **({"cursor": cursor} if cursor else {})}
        page = http.get("/v1/kg/triples", params=params).json()
        assert len(page["triples"]) <= 50
        seen += [(t["head"], t["relation"], t["tail"]) for t in page["triples"]]
        pages += 1
        cursor = page["next_cursor"]
        if cursor is None:
            break
    assert seen == list(zip(want["head"], want["relation"], want["tail"])) and pages == -(-len(want) // 50)
    one = http.get("/v1/kg/triples", params={"head": "apple", "tail": "CounterTop"}).json()
    assert {(t["head"], t["tail"]) for t in one["triples"]} == {("Apple", "CounterTop")}
    assert one["filters"] == {"head": "Apple", "tail": "CounterTop"}
    for params, status in (({"cursor": "bogus!"}, 422), ({"limit": 0}, 422), ({"limit": 1001}, 422),
                           ({"relation": "under"}, 404), ({"split": "dev"}, 404), ({"head": "Aple"}, 404)):
        assert http.get("/v1/kg/triples", params=params).status_code == status, params


def test_client_and_cli_against_the_server(server: Server, data: Data) -> None:
    with EmbeddingClient(server.url) as client:
        assert client.health() and client.ready()["ready"]
        assert {m["model"] for m in client.models()} == {GRAPH, ROBOCSE}
        table = load_embeddings(GRAPH, root=data.store)
        assert np.array_equal(np.asarray(client.vector(GRAPH, "Apple"), np.float32), table.vector("Apple"))
        ranked = client.rank(GRAPH, "Apple", ["Sofa", "Fridge"])
        assert ranked["choice"] == rank_candidates(table, "Apple", ["Sofa", "Fridge"]).choice
        assert len(client.rank_many(GRAPH, [("Apple", ["Sofa"]), ("Bed", ["Pillow"])])["results"]) == 2
        assert client.similar(GRAPH, "Fridge", k=3)["results"][0]["name"] == table.most_similar("Fridge", 1)[0][0]
        assert "on" in client.kg_entity("DiningTable")["incoming"]
        triples = pd.read_parquet(data.kg / "triples.parquet")
        assert len(list(client.triples(relation="in", limit=7))) == int((triples.relation == "in").sum())
        with pytest.raises(ServiceError) as err:
            client.rank(GRAPH, "Aple", ["Sofa"])
        assert err.value.status == 404 and "Apple" in err.value.did_you_mean
    args = ["embeddings", "similar", f"{ROBOCSE}", "sink basin", "-k", "4", "--kind", "object"]
    run = [sys.executable, "-m", "pipeline", "--project", str(ROOT)]
    remote = subprocess.run([*run, *args, "--url", server.url], capture_output=True, text=True, env=clean_env(),
                            cwd=data.root, timeout=60)
    local = subprocess.run([*run, "embeddings", "--root", str(data.store), *args[1:]], capture_output=True, text=True,
                           env=clean_env(), cwd=data.root, timeout=60)
    assert remote.returncode == 0 and local.returncode == 0, remote.stderr + local.stderr
    assert f"from {server.url}" in remote.stdout.splitlines()[0]
    assert remote.stdout.splitlines()[1:] == local.stdout.splitlines()[1:]
    bad = subprocess.run([*run, *args[:3], "sink basn", "--url", server.url], capture_output=True, text=True,
                         env=clean_env(), cwd=data.root, timeout=60)
    assert bad.returncode == 2 and "did you mean 'SinkBasin'" in bad.stderr


def test_the_fastapi_route_answers_as_the_guard(data: Data) -> None:
    """The guard answers the POST routes itself; the app's documented routes give the same bytes."""
    import asyncio

    from app.serve.app import ServeConfig, create_app

    guard = create_app(ServeConfig(store=data.store, kg=data.kg))

    async def both(path: str, body: dict) -> tuple[httpx.Response, httpx.Response]:
        async with httpx.AsyncClient(transport=httpx.ASGITransport(app=guard), base_url="http://localhost") as a, \
                httpx.AsyncClient(transport=httpx.ASGITransport(app=guard.app), base_url="http://localhost") as b:
            return await a.post(path, json=body), await b.post(path, json=body)

    for path, body in (("/v1/rank", {"model": ROBOCSE, "query": "Apple", "candidates": ["Bed", "Fridge", "Nope"]}),
                       ("/v1/similar", {"model": ROBOCSE, "entity": "Apple", "k": 4})):
        direct, routed = asyncio.run(both(path, body))
        assert direct.status_code == routed.status_code == 200 and direct.content == routed.content


# -- a server whose files change while it runs -----------------------------------------
@pytest.fixture
def live(tmp_path: Path, data: Data) -> Iterator[tuple[Server, Data]]:
    own = Data(tmp_path, tmp_path / "store", tmp_path / "kg")
    shutil.copytree(data.store, own.store)
    shutil.copytree(data.kg, own.kg)
    s = start_server(own.store, own.kg, tmp_path)
    yield s, own
    s.stop()


def test_new_version_served_without_restart(live: tuple[Server, Data], contract: Contract) -> None:
    from models.store.versions import write_version

    server, own = live
    with server.client(event_hooks={"response": [contract.check]}) as http:
        before = http.get(f"/v1/models/{GRAPH}/current/entities/Apple").json()["version"]
        old = load_embeddings(GRAPH, root=own.store)
        sv = write_version(GRAPH, old.entities, old.kinds, np.array(old.vectors) * 2 + 0.5, source="test:rescaled",
                           alias=old.alias, root=own.store)
        assert sv.created_new and sv.entry.version != before
        after = http.get(f"/v1/models/{GRAPH}/current/entities/Apple")
        assert after.json()["version"] == sv.entry.version and after.headers["etag"] == f'"{sv.entry.version}"'
        listed = {m["model"]: m for m in http.get("/v1/models").json()["models"]}[GRAPH]
        assert listed["current"] == listed["latest"] == sv.entry.version and len(listed["versions"]) == 2
        # the old version is still there by its id, immutable
        assert http.get(f"/v1/models/{GRAPH}/{before}/entities/Apple").json()["version"] == before
        ranked = http.post("/v1/rank", json={"model": GRAPH, "query": "Apple", "candidates": ["Sofa"]}).json()
        assert ranked["version"] == sv.entry.version


def test_a_corrupted_table_is_503_for_its_model_only(live: tuple[Server, Data], contract: Contract) -> None:
    server, own = live
    with server.client(event_hooks={"response": [contract.check]}) as http:
        assert http.get(f"/v1/models/{ROBOCSE}/current/entities/Apple").status_code == 200  # loaded and cached
        table = own.store / ROBOCSE / load_embeddings(ROBOCSE, root=own.store).version / "embeddings.parquet"
        data = bytearray(table.read_bytes())
        data[len(data) // 2] ^= 0xFF
        table.chmod(0o644)
        table.write_bytes(bytes(data))
        for request in (lambda: http.get(f"/v1/models/{ROBOCSE}/current/entities/Apple"),
                        lambda: http.post("/v1/rank", json={"model": ROBOCSE, "query": "Apple", "candidates": ["Bed"]}),
                        lambda: http.post("/v1/similar", json={"model": ROBOCSE, "entity": "Apple"})):
            r = request()
            assert r.status_code == 503, r.text
            assert r.json()["code"] == "model_unavailable"
            detail = r.json()["detail"]
            assert ROBOCSE in detail and "re-import it" in detail and str(own.store) not in detail
        assert http.get(f"/v1/models/{GRAPH}/current/entities/Apple").status_code == 200
        ready = http.get("/readyz").json()
        assert ready["ready"] is True and ready["models"][ROBOCSE]["status"] == "unavailable"
        assert ready["models"][GRAPH]["status"] == "ok"


@pytest.mark.slow
def test_kg_rebuilt_while_serving_and_stale_cursor(live: tuple[Server, Data], contract: Contract) -> None:
    import pyarrow.parquet as pq

    server, own = live
    with server.client(event_hooks={"response": [contract.check]}) as http:
        first = http.get("/v1/kg/triples", params={"limit": 5}).json()
        table = pq.read_table(own.kg / "triples.parquet")
        pq.write_table(table.slice(1), own.kg / "triples.parquet")  # one triple fewer
        time.sleep(0.01)
        gone = http.get("/v1/kg/triples", params={"limit": 5, "cursor": first["next_cursor"]})
        assert gone.status_code == 410 and gone.json()["code"] == "stale_cursor"
        again = http.get("/v1/kg/triples", params={"limit": 5}).json()
        assert again["kg"] != first["kg"] and again["triples"][0] == first["triples"][1]
        (own.kg / "triples.parquet").unlink()
        r = http.get("/v1/kg/entities/DiningTable")
        assert r.status_code == 503 and "build_kg" in r.json()["detail"]
        assert http.post("/v1/rank", json={"model": GRAPH, "query": "Apple", "candidates": ["Bed"]}).status_code == 200
        assert http.get("/readyz").status_code == 503


# -- safety ------------------------------------------------------------------------------
@pytest.mark.slow
def test_token_is_required_with_a_token_file(tmp_path: Path, data: Data) -> None:
    token = "s3cret-token-of-some-length"
    token_file = tmp_path / "token"
    token_file.write_text(token + "\n")
    token_file.chmod(0o600)
    server = start_server(data.store, data.kg, tmp_path, "--token-file", str(token_file))
    try:
        with server.client() as http:
            assert http.get("/healthz").status_code == 200
            for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": token},
                            {"Authorization": f"Bearer {token}x"}, {"Authorization": f"Basic {token}"}):
                for r in (http.get("/v1/models", headers=headers), http.get("/readyz", headers=headers),
                          http.post("/v1/rank", headers=headers,
                                    json={"model": GRAPH, "query": "Apple", "candidates": ["Bed"]}),
                          http.get("/openapi.json", headers=headers)):
                    assert r.status_code == 401, (headers, r.request.url)
                    assert r.headers["www-authenticate"] == "Bearer"
            good = {"Authorization": f"Bearer {token}"}
            assert http.get("/v1/models", headers=good).status_code == 200
            assert http.post("/v1/rank", headers=good,
                             json={"model": GRAPH, "query": "Apple", "candidates": ["Bed"]}).status_code == 200
        with EmbeddingClient(server.url, token=token) as client:
            assert client.rank(GRAPH, "Apple", ["Bed"])["choice"] == 0
        with EmbeddingClient(server.url) as client, pytest.raises(ServiceError) as err:
            client.models()
        assert err.value.status == 401
    finally:
        server.stop()


def _serve(*args: str, cwd: Path, env: dict[str, str] | None = None, prelude: str = ""
           ) -> subprocess.CompletedProcess[str]:
    code = f"{prelude}import sys; from pipeline.cli import main; sys.argv = ['pipeline', *sys.argv[1:]]; main()"
    return subprocess.run([sys.executable, "-c", code, "--project", str(ROOT), "serve", *args], cwd=cwd,
                          env=env or clean_env(), capture_output=True, text=True, timeout=60)


def test_non_loopback_needs_a_token_file_and_the_extra_is_named(tmp_path: Path, data: Data) -> None:
    refused = _serve("--host", "0.0.0.0", "--store", str(data.store), cwd=tmp_path)
    assert refused.returncode == 2 and "--token-file" in refused.stderr
    short = tmp_path / "short"
    short.write_text("abc\n")
    weak = _serve("--token-file", str(short), "--store", str(data.store), cwd=tmp_path)
    assert weak.returncode == 2 and "at least 16" in weak.stderr
    # Without FastAPI (as without the serve extra): the install command, not a traceback.
    missing = _serve("--store", str(data.store), cwd=tmp_path, prelude="import sys; sys.modules['fastapi'] = None; ")
    assert missing.returncode == 2 and "[serve]" in missing.stderr and "Traceback" not in missing.stderr
