"""The HTTP service: FastAPI app factory, its endpoints, and the guard in front of them.

Endpoints (JSON, OpenAPI at ``/docs`` and ``/openapi.json``; docs/CONTRACTS.md,
"HTTP service", is the contract):

- ``GET /v1/models``: every model, its versions, ``current`` and ``latest``, dims,
  entity counts, provenance hashes.
- ``GET /v1/models/{model}/{version}/entities/{entity}``: one vector; ``ETag`` is the
  version id (a hash of the table's content), ``Cache-Control: immutable`` when
  ``version`` is a full version id, ``no-cache`` for ``current``/``latest``/prefixes.
- ``POST /v1/similar``: top-k names by cosine to an entity or a vector.
- ``POST /v1/rank``: candidates ranked as Algorithm 1 ranks sub-goals
  (:mod:`models.serve.rank`); one query or a batch.
- ``GET /v1/kg/entities/{entity}``, ``GET /v1/kg/triples``: the knowledge graph.
- ``GET /healthz`` (the process answers), ``GET /readyz`` (the store and the KG load).

The guard (:class:`Guard`, plain ASGI): with a token, every request but ``/healthz``
needs ``Authorization: Bearer <token>`` (compared in constant time); a body over
``max_body`` bytes is refused with 413 before it is read whole.
"""
from __future__ import annotations

import hmac
import logging
from collections.abc import Awaitable, Callable, MutableMapping, Sequence
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from fastapi import FastAPI, Query, Request
from fastapi import Path as PathParam
from fastapi.responses import Response
from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError, model_validator

from models.serve.errors import ServiceError
from models.serve.kg_source import DEFAULT_LIMIT, MAX_LIMIT, KGSource
from models.serve.rank import Ranking
from models.serve.store_source import ServedTable, StoreSource
from models.store.index import CURRENT

log = logging.getLogger(__name__)

#: Limits of one request (docs/CONTRACTS.md, "HTTP service").
MAX_BODY = 1 << 20
MAX_NAME = 256
MAX_CANDIDATES = 1024
MAX_QUERIES = 1024
MAX_DIM = 4096

Name = Annotated[str, StringConstraints(min_length=1, max_length=MAX_NAME)]
ModelName = Annotated[str, StringConstraints(min_length=1, max_length=64)]
VersionRef = Annotated[str, StringConstraints(min_length=1, max_length=64)]
Finite = Annotated[float, Field(allow_inf_nan=False)]

try:
    import orjson

    def dumps(obj: Any) -> bytes:
        return orjson.dumps(obj)
except ImportError:  # orjson is in the serve extra; the standard library serves as well, slower
    import json

    def dumps(obj: Any) -> bytes:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False).encode()


class JSON(Response):
    media_type = "application/json"

    def render(self, content: Any) -> bytes:
        return dumps(content)


@dataclass(frozen=True)
class ServeConfig:
    """What one service serves: the store folder, the KG folder (None: no KG), the token (None: none)."""

    store: Path
    kg: Path | None = None
    token: str | None = None
    max_body: int = MAX_BODY


# -- request bodies -------------------------------------------------------------------
class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SimilarRequest(_Body):
    model: ModelName
    version: VersionRef = CURRENT
    entity: Name | None = Field(None, description="the name to find neighbours of (itself excluded)")
    vector: list[Finite] | None = Field(None, max_length=MAX_DIM, description="or a vector of the model's dim")
    k: int = Field(10, ge=1, description="at most the model's number of names")
    kind: Name | None = Field(None, description="only names of this kind (object, room, ...)")

    @model_validator(mode="after")
    def _one_query(self) -> SimilarRequest:
        if (self.entity is None) == (self.vector is None):
            raise ValueError("give exactly one of 'entity' and 'vector'")
        return self


class RankQuery(_Body):
    query: Name
    candidates: list[Name] = Field(max_length=MAX_CANDIDATES)


class RankRequest(_Body):
    model: ModelName
    version: VersionRef = CURRENT
    query: Name | None = Field(None, description="the goal type (single form)")
    candidates: list[Name] | None = Field(None, max_length=MAX_CANDIDATES,
                                          description="the types in view, in your tie order (nearest first)")
    queries: list[RankQuery] | None = Field(None, max_length=MAX_QUERIES, description="or a batch of queries")
    unknown_query: Literal["error", "tie"] = Field(
        "error", description="a query the model lacks: 404 (error), or every candidate ties (tie, the policy's rule)")

    @model_validator(mode="after")
    def _one_form(self) -> RankRequest:
        single = self.query is not None or self.candidates is not None
        if single == (self.queries is not None) or (single and (self.query is None or self.candidates is None)):
            raise ValueError("give either 'query' and 'candidates', or 'queries' (a list of them)")
        return self


# -- the guard ------------------------------------------------------------------------
Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


#: A route the guard answers itself: the request body -> (status, JSON bytes).
Direct = Callable[[bytes], Awaitable[tuple[int, bytes]]]


class Guard:
    """Bearer-token check and request-body limit in front of the app (plain ASGI: a body
    is read here, at most ``max_body`` bytes, then handed on), and the hot route:
    ``POST /v1/rank`` is answered here, by the same function as the app's
    documented route (:func:`create_app`), without the framework's per-request layers."""

    def __init__(self, app: ASGIApp, token: str | None, max_body: int,
                 direct: dict[tuple[str, str], Direct] | None = None, open_paths: tuple[str, ...] = ("/healthz",)):
        self.app = app
        self.expected = f"Bearer {token}".encode() if token else None
        self.max_body = max_body
        self.direct = direct or {}
        self.open_paths = open_paths

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope["headers"])
        if self.expected is not None and scope["path"] not in self.open_paths:
            given = headers.get(b"authorization", b"")
            if not hmac.compare_digest(given, self.expected):
                why = "missing bearer token" if not given else "wrong bearer token"
                await _reply(send, 401, dumps({"detail": f"{why}: send 'Authorization: Bearer <token>'",
                                               "code": "unauthorized"}), [(b"www-authenticate", b"Bearer")])
                return
        length = headers.get(b"content-length")
        if length is not None and (not length.isdigit() or int(length) > self.max_body):
            await _reply(send, 413, _too_large(self.max_body))
            return
        body = b""
        if scope["method"] not in ("GET", "HEAD"):
            chunks = []
            seen = 0
            while True:
                message = await receive()
                if message["type"] != "http.request":
                    return  # the client went away
                chunk = message.get("body", b"")
                seen += len(chunk)
                if seen > self.max_body:
                    await _reply(send, 413, _too_large(self.max_body))
                    return
                chunks.append(chunk)
                if not message.get("more_body", False):
                    break
            body = b"".join(chunks)
        direct = self.direct.get((scope["method"], scope["path"]))
        if direct is not None:
            status, data = await direct(body)
            await _reply(send, status, data)
            return
        delivered = False

        async def replay() -> Message:
            """The body read above, then what the connection says next (a disconnect)."""
            nonlocal delivered
            if not delivered:
                delivered = True
                return {"type": "http.request", "body": body, "more_body": False}
            return await receive()

        await self.app(scope, replay, send)


def _too_large(limit: int) -> bytes:
    return dumps({"detail": f"request body over {limit} bytes", "code": "body_too_large"})


async def _reply(send: Send, status: int, data: bytes, extra: Sequence[tuple[bytes, bytes]] = ()) -> None:
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(data)).encode()),
                            *extra]})
    await send({"type": "http.response.body", "body": data})


# -- the app --------------------------------------------------------------------------
def _ranking_body(r: Ranking, candidates: list[str]) -> dict[str, Any]:
    scores = r.scores.tolist()
    return {
        "query": r.query, "query_known": r.query_known, "choice": r.choice,
        "ranked": [{"index": i, "candidate": candidates[i], "score": None if scores[i] != scores[i] else scores[i],
                    "rank": r.ranks[i]} for i in r.order],
    }


def _check_k(served: ServedTable, k: int) -> None:
    n = len(served.table.names)
    if k > n:
        raise ServiceError(422, "k_too_large", f"k = {k} is more than the {n} names of {served.entry.ref}")


def _check_kind(served: ServedTable, kind: str | None) -> None:
    if kind is not None:
        kinds = sorted(set(served.table.kinds))
        if kind not in kinds:
            from models.serve.errors import close_matches

            raise ServiceError(422, "unknown_kind", f"{served.entry.ref} has no entity of kind {kind!r} "
                                                    f"(kinds: {', '.join(kinds)})", close_matches(kind, kinds))


def _nearest_to_vector(served: ServedTable, vector: list[float], k: int, kind: str | None) -> list[dict[str, Any]]:
    table = served.table
    if len(vector) != table.dim:
        raise ServiceError(422, "wrong_dim", f"vector has {len(vector)} components, {served.entry.ref} has dim "
                                             f"{table.dim}")
    v = np.asarray(vector, dtype=np.float64)
    norm = float(np.linalg.norm(v))
    if not norm > 0:
        raise ServiceError(422, "zero_vector", "the vector is all zeros: it has no direction to compare")
    row_sims = served.unit @ (v / norm)
    if kind is not None:
        row_sims = np.where(np.asarray(table.kinds) == kind, row_sims, -np.inf)
    rows = served.name_rows
    sims = np.array([row_sims[r].max() for r in rows]) if len(rows) != len(row_sims) else row_sims
    finite = sims[np.isfinite(sims)]
    mean = float(finite.mean()) if finite.size else 0.0
    sd = float(finite.std()) if finite.size > 1 else 0.0
    names = table.names
    order = sorted(np.flatnonzero(np.isfinite(sims)).tolist(), key=lambda g: (-sims[g], names[g]))[:k]
    return [{"rank": rank, "name": names[g], "score": float(sims[g]),
             "z": (float(sims[g]) - mean) / sd if sd > 0 else 0.0} for rank, g in enumerate(order, 1)]


def create_app(config: ServeConfig) -> Any:
    """The service for ``config``, wrapped in its :class:`Guard` (an ASGI app for uvicorn)."""
    store = StoreSource(config.store)
    graph = KGSource(config.kg)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> Any:
        state = readiness()
        log.info("serve: store %s, KG %s: %s", config.store, config.kg, state)
        yield

    app = FastAPI(title="spatial-embeddings", version="1",
                  description="The knowledge graph and the embedding store, read-only; `POST /v1/rank` ranks "
                              "sub-goals as Algorithm 1 does.",
                  default_response_class=JSON, lifespan=lifespan)

    @app.exception_handler(ServiceError)
    async def _service_error(_request: Request, exc: ServiceError) -> Response:
        return JSON(exc.body(), status_code=exc.status)

    def readiness() -> dict[str, Any]:
        state: dict[str, Any] = {"ready": False, "store": "ok", "models": {}, "kg": None}
        try:
            index = store.index()
        except ServiceError as exc:
            state["store"] = exc.message
            return state
        for model in sorted(index.models):
            try:
                served = store.table(model, CURRENT)
                state["models"][model] = {"status": "ok", "version": served.version}
            except ServiceError as exc:
                state["models"][model] = {"status": "unavailable", "detail": exc.message}
        kg_ok = True
        if config.kg is not None:
            try:
                state["kg"] = {"status": "ok", "kg": graph.graph().kg_id}
            except ServiceError as exc:
                state["kg"], kg_ok = {"status": "unavailable", "detail": exc.message}, False
        serving = any(m["status"] == "ok" for m in state["models"].values())
        state["ready"] = serving and kg_ok
        if not index.models:
            state["store"] = "the embedding store is empty"
        return state

    @app.get("/healthz", summary="The process answers")
    async def healthz() -> Any:
        return JSON({"status": "ok"})

    @app.get("/readyz", summary="Whether the store and the KG load (503 when not)")
    async def readyz() -> Any:
        state = readiness()
        return JSON(state, status_code=200 if state["ready"] else 503)

    @app.get("/v1/models", summary="Every model with its versions, current and latest")
    async def models() -> Any:
        index = store.index()
        out = []
        for model in sorted(index.models):
            entries = index.models[model]
            current = store.resolve(model, CURRENT).version
            out.append({
                "model": model, "current": current, "latest": entries[-1].version,
                "versions": [{"version": e.version, "seq": e.seq, "dim": e.dim, "entities": e.rows, "bytes": e.bytes,
                              "source": e.source, "origin": e.origin, **store.provenance(e)} for e in entries],
            })
        return JSON({"models": out})

    @app.get("/v1/models/{model}/{version}/entities/{entity}", summary="One vector")
    async def entity(request: Request,
                     model: Annotated[str, PathParam(max_length=64)],
                     version: Annotated[str, PathParam(max_length=64, description="current, latest, an id or prefix")],
                     entity: Annotated[str, PathParam(max_length=MAX_NAME)]) -> Any:
        served = store.table(model, version)
        etag = f'"{served.version}"'
        headers = {"ETag": etag,
                   "Cache-Control": "public, max-age=31536000, immutable" if version == served.version else "no-cache"}
        match = request.headers.get("if-none-match")
        if match is not None and (match.strip() == "*" or etag in [m.strip() for m in match.split(",")]):
            served.resolve(entity)  # a 404 stays a 404
            return Response(status_code=304, headers=headers)
        rows = served.resolve(entity)
        vector = served.table.vector(entity)
        return JSON({"model": served.entry.model, "version": served.version, "entity": entity, "rows": rows,
                     "kind": served.kind_of(rows[0]), "dim": served.table.dim, "vector": vector.tolist()},
                    headers=headers)

    @app.post("/v1/similar", summary="Top-k names by cosine to an entity or a vector")
    async def similar(body: SimilarRequest) -> Any:
        served = store.table(body.model, body.version)
        _check_k(served, body.k)
        _check_kind(served, body.kind)
        rows = None
        if body.entity is not None:
            rows = served.resolve(body.entity)
            results = [{"rank": n.rank, "name": n.name, "score": n.cosine, "z": n.z}
                       for n in served.table.neighbours(body.entity, body.k, kind=body.kind)]
        else:
            assert body.vector is not None
            results = _nearest_to_vector(served, body.vector, body.k, body.kind)
        return JSON({"model": served.entry.model, "version": served.version, "entity": body.entity, "rows": rows,
                     "kind": body.kind, "results": results})

    def answer_rank(body: RankRequest) -> dict[str, Any]:
        served = store.table(body.model, body.version)
        if body.queries is None:
            assert body.query is not None and body.candidates is not None  # the model's validator
            asked = [RankQuery(query=body.query, candidates=body.candidates)]
        else:
            asked = body.queries
        results = []
        for q in asked:
            if body.unknown_query == "error" and not served.table.has(q.query):
                served.resolve(q.query)
            results.append(_ranking_body(served.ranker.rank(q.query, q.candidates), q.candidates))
        head = {"model": served.entry.model, "version": served.version}
        return {**head, **results[0]} if body.queries is None else {**head, "results": results}

    @app.post("/v1/rank", summary="Candidates ranked as Algorithm 1 ranks sub-goals")
    async def rank(body: RankRequest) -> Any:
        return JSON(answer_rank(body))

    async def rank_direct(raw: bytes) -> tuple[int, bytes]:
        """``POST /v1/rank`` as the guard answers it: :func:`answer_rank`, the body parsed
        by the same model (422 in FastAPI's layout when it does not fit)."""
        try:
            body = RankRequest.model_validate_json(raw)
        except ValidationError as exc:
            errors = exc.errors(include_url=False, include_context=False, include_input=False)
            return 422, dumps({"detail": [{**e, "loc": ["body", *e["loc"]]} for e in errors]})
        try:
            return 200, dumps(answer_rank(body))
        except ServiceError as exc:
            return exc.status, dumps(exc.body())

    @app.get("/v1/kg/entities/{entity}", summary="An entity's kind and its triples grouped by relation")
    async def kg_entity(entity: Annotated[str, PathParam(max_length=MAX_NAME)]) -> Any:
        return JSON(graph.graph().entity_view(entity))

    @app.get("/v1/kg/triples", summary="Triples by head, relation, tail and split, a page at a time")
    async def kg_triples(head: Annotated[str | None, Query(max_length=MAX_NAME)] = None,
                         relation: Annotated[str | None, Query(max_length=MAX_NAME)] = None,
                         tail: Annotated[str | None, Query(max_length=MAX_NAME)] = None,
                         split: Annotated[str | None, Query(max_length=MAX_NAME)] = None,
                         limit: Annotated[int, Query(ge=1, le=MAX_LIMIT)] = DEFAULT_LIMIT,
                         cursor: Annotated[str | None, Query(max_length=MAX_NAME)] = None) -> Any:
        return JSON(graph.graph().triples(head, relation, tail, split, limit, cursor))

    return Guard(app, config.token, config.max_body, direct={("POST", "/v1/rank"): rank_direct})
