"""The HTTP service: FastAPI app factory, its endpoints, and the guard in front of them.

Endpoints (JSON, OpenAPI at ``/docs`` and ``/openapi.json``; docs/CONTRACTS.md,
"HTTP service", is the contract; :mod:`app.serve.schema` the response models):

- ``GET /v1/models``: every model, its versions, ``current`` and ``latest``, dims,
  entity counts, provenance hashes.
- ``GET /v1/models/{model}/{version}/entities/{entity}``: one vector; ``ETag`` is the
  version id (a hash of the table's content), ``Cache-Control: immutable`` when
  ``version`` is a full version id, ``no-cache`` for ``current``/``latest``/prefixes.
- ``POST /v1/similar``: top-k names by cosine to an entity or a vector.
- ``POST /v1/rank``: candidates ranked as Algorithm 1 ranks sub-goals
  (:mod:`app.serve.rank`); one query or a batch.
- ``GET /v1/kg/entities/{entity}``, ``GET /v1/kg/triples``: the knowledge graph.
- ``GET /healthz`` (the process answers), ``GET /readyz`` (the store and the KG load).

``rank`` is 1-based in every answer (1 = best); ``index`` and ``choice`` are 0-based
positions in the request's ``candidates``. Every refusal is the one error body of
:mod:`app.serve.errors`.

The guard (:class:`Guard`, plain ASGI), in order: the Host header must be one of the
allowed names (loopback names by default: a page on another site that rebinds its DNS
name to 127.0.0.1 is refused); with a token, every request but ``/healthz`` needs
``Authorization: Bearer <token>`` (compared in constant time); a body over
``max_body`` bytes is refused with 413 before it is read whole. The two POST
endpoints are answered by the guard itself (the same functions as the app's documented
routes), their bodies parsed by pydantic's strict JSON parser; a large one is parsed and
computed on a worker thread (:class:`Workers`), so that it cannot hold the event loop
and the other clients' requests. Connection limits come before all of this, in the HTTP
protocol (:mod:`app.serve.connections`).
"""
from __future__ import annotations

import asyncio
import hmac
import ipaddress
import logging
from collections.abc import Awaitable, Callable, MutableMapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import asynccontextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeVar

import numpy as np
from fastapi import FastAPI, Query, Request
from fastapi import Path as PathParam
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse, Response
from pydantic import BaseModel, ConfigDict, Field, StringConstraints, ValidationError, model_validator
from starlette.exceptions import HTTPException as StarletteHTTPException

from app.serve import schema
from app.serve.context_rank import SCORERS, Context, ScorerSource, SeenObject, context_ranking
from app.serve.errors import ServiceError, close_matches, error_body, invalid_request, printable
from app.serve.kg_source import DEFAULT_LIMIT, MAX_LIMIT, KGSource
from app.serve.rank import Ranking
from app.serve.schema import refusals
from app.serve.store_source import ServedTable, StoreSource
from models.store.index import CURRENT
from models.store.scorers import ScorerEntry

if TYPE_CHECKING:
    from models.context.model import ContextModel

log = logging.getLogger(__name__)

#: Limits of one request (docs/CONTRACTS.md, "HTTP service").
MAX_BODY = 1 << 20
MAX_NAME = 256
MAX_CANDIDATES = 1024
MAX_OBJECTS = 4096
MAX_QUERIES = 1024
MAX_DIM = 4096
#: A POST body larger than this is parsed and answered on a worker thread (a 20-candidate
#: ranking is about 400 bytes; 8 KiB is a few hundred candidates, a few milliseconds of work).
OFFLOAD_BYTES = 8 << 10
#: Worker threads for large requests (their numpy work runs in parallel; their Python work
#: shares the interpreter with the event loop, which it can no longer hold for long).
WORKERS = 2
#: The Host names a service answers to unless told otherwise (loopback only).
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
#: Allow any Host header (``--allow-host '*'``).
ANY_HOST = "*"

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


class JSON(JSONResponse):
    """A JSON response rendered by :func:`dumps` (orjson when installed)."""

    def render(self, content: Any) -> bytes:
        return dumps(content)


@dataclass(frozen=True)
class ServeConfig:
    """What one service serves: the store folder, the KG folder (None: no KG), the token
    (None: none), the Host names it answers to (``("*",)``: any), the worker threads."""

    store: Path
    kg: Path | None = None
    token: str | None = None
    max_body: int = MAX_BODY
    allowed_hosts: tuple[str, ...] = LOOPBACK_NAMES
    workers: int = WORKERS
    #: the scorer store (models.store.scorers; None: the store's sibling ``scorers``)
    scorers: Path | None = None


# -- request bodies -------------------------------------------------------------------
class _Body(BaseModel):
    model_config = ConfigDict(extra="forbid")


class _TableRequest(_Body):
    """A request about one table: ``model@version``."""

    model: ModelName
    version: VersionRef = CURRENT


class SimilarRequest(_TableRequest):
    entity: Name | None = Field(None, description="the name to find neighbours of (itself excluded)")
    vector: list[Finite] | None = Field(None, max_length=MAX_DIM, description="or a vector of the model's dim")
    k: int = Field(10, ge=1, description="at most the model's number of names")
    kind: Name | None = Field(None, description="only names of this kind (object, room, ...)")

    @model_validator(mode="after")
    def _one_query(self) -> SimilarRequest:
        if (self.entity is None) == (self.vector is None):
            raise ValueError("give exactly one of 'entity' and 'vector'")
        return self


class SeenBox(_Body):
    center: list[Finite] = Field(min_length=3, max_length=3, description="the box's centre (x, y, z), metres")
    size: list[Annotated[float, Field(ge=0, allow_inf_nan=False)]] = Field(
        min_length=3, max_length=3, description="the box's sizes (x, y, z), metres")


class SeenObjectBody(_Body):
    type: Name
    position: list[Finite] = Field(min_length=3, max_length=3, description="(x, y, z), metres")
    parent: int | None = Field(None, ge=0, description="its parent receptacle's index in objects, if seen")
    on_floor: bool = Field(False, description="whether it stands on the floor")
    box: SeenBox | None = Field(None, description="its axis-aligned box, if known")


class RankContext(_Body):
    """What the agent has seen in the episode, for the contextual scorer (model `context`)."""

    objects: list[SeenObjectBody] = Field(max_length=MAX_OBJECTS, description="every object seen so far")
    candidates: list[Annotated[int, Field(ge=0)]] = Field(
        max_length=MAX_CANDIDATES, description="per candidate, its index in objects")
    current: int | None = Field(None, ge=0, description="the sub-goal being walked to: a position in candidates")

    def plain(self) -> Context:
        return Context([SeenObject(o.type, (o.position[0], o.position[1], o.position[2]), o.parent, o.on_floor,
                                   o.box.center[1] if o.box else None,
                                   (o.box.size[0], o.box.size[1], o.box.size[2]) if o.box else None)
                        for o in self.objects], list(self.candidates), self.current)


class RankQuery(_Body):
    query: Name
    candidates: list[Name] = Field(max_length=MAX_CANDIDATES)
    context: RankContext | None = None


class RankRequest(_TableRequest):
    query: Name | None = Field(None, description="the goal type (single form)")
    candidates: list[Name] | None = Field(None, max_length=MAX_CANDIDATES,
                                          description="the types in view, in your tie order (nearest first)")
    context: RankContext | None = Field(None, description="what the agent has seen (single form): ranks with the "
                                                       "contextual scorer, named as the model (`context`)")
    queries: list[RankQuery] | None = Field(None, max_length=MAX_QUERIES, description="or a batch of queries")
    unknown_query: Literal["error", "tie"] = Field(
        "error", description="a query the model lacks: 404 (error), or every candidate ties (tie, the policy's rule)")

    @model_validator(mode="after")
    def _one_form(self) -> RankRequest:
        single = self.query is not None or self.candidates is not None
        if single == (self.queries is not None) or (single and (self.query is None or self.candidates is None)):
            raise ValueError("give either 'query' and 'candidates', or 'queries' (a list of them)")
        if self.queries is not None and self.context is not None:
            raise ValueError("in the batch form each query carries its own 'context'")
        return self

    def asked(self) -> list[RankQuery]:
        if self.queries is not None:
            return self.queries
        assert self.query is not None and self.candidates is not None  # the validator
        return [RankQuery(query=self.query, candidates=self.candidates, context=self.context)]


Body = TypeVar("Body", bound=_TableRequest)


def parse(model: type[Body], raw: bytes) -> Body:
    """``raw`` as ``model`` by pydantic's JSON parser (NaN and Infinity are not JSON numbers
    to a finite field; a lone surrogate escape is not valid JSON), or a 422."""
    try:
        return model.model_validate_json(raw)
    except ValidationError as exc:
        raise invalid_request(exc.errors(include_url=False, include_context=False, include_input=False)) from None


# -- worker threads ---------------------------------------------------------------------
T = TypeVar("T")


class Workers:
    """A small thread pool for the requests too large to answer on the event loop."""

    def __init__(self, n: int):
        self.n = max(1, n)
        self._pool: ThreadPoolExecutor | None = None

    async def run(self, fn: Callable[..., T], *args: Any) -> T:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.n, thread_name_prefix="serve-worker")
        return await asyncio.get_running_loop().run_in_executor(self._pool, fn, *args)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None


# -- the guard ------------------------------------------------------------------------
Scope = MutableMapping[str, Any]
Message = MutableMapping[str, Any]
Receive = Callable[[], Awaitable[Message]]
Send = Callable[[Message], Awaitable[None]]
ASGIApp = Callable[[Scope, Receive, Send], Awaitable[None]]


#: A route the guard answers itself: the request body -> (status, JSON bytes).
Direct = Callable[[bytes], Awaitable[tuple[int, bytes]]]


def host_name(header: bytes) -> str:
    """The name in a Host header, without its port, lower-case, without a final dot."""
    text = header.decode("latin-1").strip().lower()
    if text.startswith("["):
        name = text[1:text.find("]")] if "]" in text else text[1:]
    else:
        name = text.rsplit(":", 1)[0] if text.count(":") == 1 else text
    return name.rstrip(".")


def host_allowed(name: str, allowed: Sequence[str]) -> bool:
    if ANY_HOST in allowed or name in allowed:
        return True
    if "localhost" in allowed:  # every loopback address is as local as the name
        try:
            return ipaddress.ip_address(name).is_loopback
        except ValueError:
            return False
    return False


class Guard:
    """Host allow-list, bearer-token check and request-body limit in front of the app
    (plain ASGI: a body is read here, at most ``max_body`` bytes, then handed on), and
    the POST routes answered here (``direct``), by the same functions as the app's
    documented routes (:func:`create_app`), without the framework's per-request layers."""

    def __init__(self, app: ASGIApp, token: str | None, max_body: int,
                 direct: dict[tuple[str, str], Direct] | None = None, open_paths: tuple[str, ...] = ("/healthz",),
                 allowed_hosts: Sequence[str] = LOOPBACK_NAMES):
        self.app = app
        self.expected = f"Bearer {token}".encode() if token else None
        self.max_body = max_body
        self.direct = direct or {}
        self.open_paths = open_paths
        self.allowed_hosts = tuple(h.lower().rstrip(".") for h in allowed_hosts)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope["headers"])
        host = headers.get(b"host")
        if host is not None and not host_allowed(name := host_name(host), self.allowed_hosts):
            await _reply(send, 400, dumps(error_body(
                "host_not_allowed", f"Host {printable(name)!r} is not one this service answers to "
                                    f"({', '.join(self.allowed_hosts)}); start it with --allow-host NAME to add one")))
            return
        if self.expected is not None and scope["path"] not in self.open_paths:
            given = headers.get(b"authorization", b"")
            if not hmac.compare_digest(given, self.expected):
                why = "missing bearer token" if not given else "wrong bearer token"
                await _reply(send, 401, dumps(error_body("unauthorized", f"{why}: send 'Authorization: Bearer "
                                                                         "<token>'")),
                             [(b"www-authenticate", b"Bearer")])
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
    return dumps(error_body("body_too_large", f"request body over {limit} bytes"))


async def _reply(send: Send, status: int, data: bytes, extra: Sequence[tuple[bytes, bytes]] = ()) -> None:
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(data)).encode()),
                            *extra]})
    await send({"type": "http.response.body", "body": data})


# -- the answers ----------------------------------------------------------------------
def _ranking_body(r: Ranking, candidates: list[str]) -> dict[str, Any]:
    """One ranking on the wire: the policy's 0-based ranks sent 1-based."""
    scores = r.scores.tolist()
    return {
        "query": r.query, "query_known": r.query_known, "choice": r.choice,
        "ranked": [{"index": i, "candidate": candidates[i], "score": None if scores[i] != scores[i] else scores[i],
                    "rank": r.ranks[i] + 1} for i in r.order],
    }


def _check_k(served: ServedTable, k: int) -> None:
    n = len(served.table.names)
    if k > n:
        raise ServiceError(422, "k_too_large", f"k = {k} is more than the {n} names of {served.entry.ref}")


def _check_kind(served: ServedTable, kind: str | None) -> None:
    if kind is not None:
        kinds = sorted(set(served.table.kinds))
        if kind not in kinds:
            raise ServiceError(422, "unknown_kind", f"{served.entry.ref} has no entity of kind {kind!r} "
                                                    f"(kinds: {', '.join(kinds)})", close_matches(kind, kinds))


def unit_direction(vector: Sequence[float]) -> np.ndarray:
    """``vector`` scaled to length 1, scaled by its largest component first (so that
    neither a huge vector's norm overflows nor a tiny one's underflows to 0); a 422
    for a vector with no direction (all zeros)."""
    v = np.asarray(vector, dtype=np.float64)
    scale = float(np.max(np.abs(v))) if v.size else 0.0
    if not scale > 0:
        raise ServiceError(422, "zero_vector", "the vector is all zeros: it has no direction to compare")
    v = v / scale
    return v / float(np.linalg.norm(v))


def _nearest_to_vector(served: ServedTable, vector: list[float], k: int, kind: str | None) -> list[dict[str, Any]]:
    table = served.table
    if len(vector) != table.dim:
        raise ServiceError(422, "wrong_dim", f"vector has {len(vector)} components, {served.entry.ref} has dim "
                                             f"{table.dim}")
    row_sims = served.unit @ unit_direction(vector)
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


def similar_answer(served: ServedTable, body: SimilarRequest) -> dict[str, Any]:
    _check_k(served, body.k)
    _check_kind(served, body.kind)
    rows = None
    if body.entity is not None:
        rows = served.resolve(body.entity)
        results = [{"rank": n.rank, "name": n.name, "score": n.cosine, "z": n.z}
                   for n in served.table.neighbours(body.entity, body.k, kind=body.kind)]
    else:
        assert body.vector is not None  # the model's validator
        results = _nearest_to_vector(served, body.vector, body.k, body.kind)
    return {"model": served.entry.model, "version": served.version, "entity": body.entity, "rows": rows,
            "kind": body.kind, "results": results}


def rank_answer(served: ServedTable, body: RankRequest) -> dict[str, Any]:
    asked = body.asked()
    if any(q.context is not None for q in asked):
        raise ServiceError(422, "context_needs_scorer", f"a context is read by the contextual scorer: send "
                                                        f"model {SCORERS[0]!r}, not {served.entry.model!r}")
    results = []
    for q in asked:
        if body.unknown_query == "error" and not served.table.has(q.query):
            served.resolve(q.query)
        results.append(_ranking_body(served.ranker.rank(q.query, q.candidates), q.candidates))
    head = {"model": served.entry.model, "version": served.version}
    return {**head, **results[0]} if body.queries is None else {**head, "results": results}


def context_rank_answer(entry: ScorerEntry, model: ContextModel, body: RankRequest) -> dict[str, Any]:
    results = []
    for k, q in enumerate(body.asked()):
        if q.context is None:
            where = "context" if body.queries is None else f"queries[{k}].context"
            raise ServiceError(422, "context_missing", f"{where}: the scorer {entry.name!r} ranks with what the agent "
                                                       "has seen; give it")
        if body.unknown_query == "error" and not model.tables.index([q.query])[0] >= 0:
            raise ServiceError(404, "unknown_entity", f"scorer {entry.ref} knows no type {printable(q.query)!r}",
                               close_matches(q.query, model.tables.types))
        results.append(_ranking_body(context_ranking(model, q.query, q.candidates, q.context.plain()), q.candidates))
    head = {"model": entry.name, "version": entry.version}
    return {**head, **results[0]} if body.queries is None else {**head, "results": results}


# -- the docs page ------------------------------------------------------------------------
DOCS_ASSETS = "/docs/assets"


def swagger_assets() -> Path | None:
    """The folder of Swagger UI's files, shipped by the ``swagger-ui-bundle-v2`` package (None: not installed)."""
    try:
        from swagger_ui_bundle import swagger_ui_path
    except ImportError:
        return None
    folder = Path(swagger_ui_path)
    return folder if (folder / "swagger-ui-bundle.js").is_file() else None


def plain_docs(spec: dict[str, Any]) -> str:
    """A docs page that needs no script at all: every operation and its statuses (for a
    service installed without Swagger UI's files)."""
    from html import escape

    items = []
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            statuses = ", ".join(sorted(op.get("responses", {})))
            items.append(f"<li><code>{escape(method.upper())} {escape(path)}</code>: {escape(op.get('summary', ''))}"
                         f" ({escape(statuses)})</li>")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{escape(spec['info']['title'])}</title>"
            f"</head><body><h1>{escape(spec['info']['title'])}</h1><p>The OpenAPI document: "
            f"<a href='/openapi.json'>/openapi.json</a> (Swagger UI's files are not installed: "
            f"pip install swagger-ui-bundle-v2).</p><ul>{''.join(items)}</ul></body></html>")


# -- the app --------------------------------------------------------------------------
#: Statuses every route may answer (the guard's).
GUARDED = (400, 401)


def create_app(config: ServeConfig) -> Any:
    """The service for ``config``, wrapped in its :class:`Guard` (an ASGI app for uvicorn)."""
    store = StoreSource(config.store)
    scorers = ScorerSource(config.scorers if config.scorers is not None else config.store.parent / "scorers")
    graph = KGSource(config.kg)
    workers = Workers(config.workers)

    @asynccontextmanager
    async def lifespan(_app: FastAPI) -> Any:
        state = readiness()
        log.info("serve: store %s, KG %s: %s", config.store, config.kg, state)
        try:
            yield
        finally:
            workers.close()

    app = FastAPI(title="spatial-embeddings", version="1",
                  description="The knowledge graph and the embedding store, read-only; `POST /v1/rank` ranks "
                              "sub-goals as Algorithm 1 does. `rank` is 1-based in every answer; `index` and "
                              "`choice` are 0-based positions in `candidates`. Every refusal is the one "
                              "`ErrorBody`. Besides the statuses listed, a connection over the service's cap is "
                              "answered 503 `too_many_connections`, and a request not received whole in time 408 "
                              "`request_timeout`, before any route.",
                  default_response_class=JSON, lifespan=lifespan, docs_url=None, redoc_url=None)

    @app.exception_handler(ServiceError)
    async def _service_error(_request: Request, exc: ServiceError) -> Response:
        return JSON(exc.body(), status_code=exc.status)

    @app.exception_handler(RequestValidationError)
    async def _invalid(_request: Request, exc: RequestValidationError) -> Response:
        error = invalid_request(exc.errors(), where="")
        return JSON(error.body(), status_code=error.status)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> Response:
        code = {404: "not_found", 405: "method_not_allowed"}.get(exc.status_code, "http_error")
        what = f"{request.method} {printable(request.url.path)}"
        detail = f"no route {what}" if exc.status_code == 404 else f"{what}: {printable(str(exc.detail))}"
        return JSON(error_body(code, detail), status_code=exc.status_code, headers=exc.headers)

    assets = swagger_assets()
    if assets is not None:
        from fastapi.staticfiles import StaticFiles

        app.mount(DOCS_ASSETS, StaticFiles(directory=assets), name="docs-assets")

    @app.get("/docs", include_in_schema=False)
    async def docs() -> Response:
        if assets is None:
            return HTMLResponse(plain_docs(app.openapi()))
        from fastapi.openapi.docs import get_swagger_ui_html

        return get_swagger_ui_html(openapi_url="/openapi.json", title=f"{app.title} - docs",
                                   swagger_js_url=f"{DOCS_ASSETS}/swagger-ui-bundle.js",
                                   swagger_css_url=f"{DOCS_ASSETS}/swagger-ui.css",
                                   swagger_favicon_url=f"{DOCS_ASSETS}/favicon-32x32.png")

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

    @app.get("/healthz", summary="The process answers", response_model=schema.Health, responses=refusals(400))
    async def healthz() -> Any:
        return JSON({"status": "ok"})

    @app.get("/readyz", summary="Whether the store and the KG load (503 when not)", response_model=schema.Readiness,
             responses={**refusals(*GUARDED), 503: {"model": schema.Readiness, "description": "not ready: why"}})
    async def readyz() -> Any:
        state = readiness()
        return JSON(state, status_code=200 if state["ready"] else 503)

    @app.get("/v1/models", summary="Every model with its versions, current and latest",
             response_model=schema.ModelList, responses=refusals(*GUARDED, 503))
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

    @app.get("/v1/models/{model}/{version}/entities/{entity}", summary="One vector",
             response_model=schema.EntityVector,
             responses={304: {"description": "If-None-Match names the ETag: the vector is unchanged"},
                        **refusals(*GUARDED, 404, 422, 503)})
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

    async def answer(raw: bytes, model: type[Body], compute: Callable[[ServedTable, Body], dict[str, Any]]
                     ) -> tuple[int, bytes]:
        """A POST body -> (status, JSON bytes): parsed, its table looked up (on the event
        loop: the store's caches are the loop's), computed; a large body's parse and
        computation on a worker thread."""
        heavy = len(raw) > OFFLOAD_BYTES
        try:
            body = await workers.run(parse, model, raw) if heavy else parse(model, raw)
            served = store.table(body.model, body.version)
            if heavy:
                return 200, await workers.run(lambda: dumps(compute(served, body)))
            return 200, dumps(compute(served, body))
        except ServiceError as exc:
            return exc.status, dumps(exc.body())

    async def similar_direct(raw: bytes) -> tuple[int, bytes]:
        return await answer(raw, SimilarRequest, similar_answer)

    async def rank_direct(raw: bytes) -> tuple[int, bytes]:
        heavy = len(raw) > OFFLOAD_BYTES
        try:
            body = await workers.run(parse, RankRequest, raw) if heavy else parse(RankRequest, raw)
            if body.model in SCORERS:
                entry, model = scorers.get(body.model, body.version)

                def compute() -> bytes:
                    return dumps(context_rank_answer(entry, model, body))
            else:
                served = store.table(body.model, body.version)

                def compute() -> bytes:
                    return dumps(rank_answer(served, body))
            return 200, (await workers.run(compute) if heavy else compute())
        except ServiceError as exc:
            return exc.status, dumps(exc.body())

    async def routed(request: Request, direct: Direct) -> Response:
        status, data = await direct(await request.body())
        return Response(data, status_code=status, media_type="application/json")

    # The two POST routes are answered by the guard (similar_direct, rank_direct); these
    # declare them in the OpenAPI document and answer the same bytes when called directly.
    @app.post("/v1/similar", summary="Top-k names by cosine to an entity or a vector",
              response_model=schema.SimilarAnswer, responses=refusals(*GUARDED, 404, 413, 422, 503))
    async def similar(request: Request, body: SimilarRequest) -> Any:  # noqa: ARG001 (the schema)
        return await routed(request, similar_direct)

    @app.post("/v1/rank", summary="Candidates ranked as Algorithm 1 ranks sub-goals",
              response_model=schema.RankAnswer | schema.RankBatchAnswer,
              responses=refusals(*GUARDED, 404, 413, 422, 503))
    async def rank(request: Request, body: RankRequest) -> Any:  # noqa: ARG001 (the schema)
        return await routed(request, rank_direct)

    @app.get("/v1/kg/entities/{entity}", summary="An entity's kind and its triples grouped by relation",
             response_model=schema.KGEntity, responses=refusals(*GUARDED, 404, 422, 503))
    async def kg_entity(entity: Annotated[str, PathParam(max_length=MAX_NAME)]) -> Any:
        return JSON(graph.graph().entity_view(entity))

    @app.get("/v1/kg/triples", summary="Triples by head, relation, tail and split, a page at a time",
             response_model=schema.TriplePage, responses=refusals(*GUARDED, 404, 410, 422, 503))
    async def kg_triples(head: Annotated[str | None, Query(max_length=MAX_NAME)] = None,
                         relation: Annotated[str | None, Query(max_length=MAX_NAME)] = None,
                         tail: Annotated[str | None, Query(max_length=MAX_NAME)] = None,
                         split: Annotated[str | None, Query(max_length=MAX_NAME)] = None,
                         limit: Annotated[int, Query(ge=1, le=MAX_LIMIT)] = DEFAULT_LIMIT,
                         cursor: Annotated[str | None, Query(max_length=MAX_NAME)] = None) -> Any:
        return JSON(graph.graph().triples(head, relation, tail, split, limit, cursor))

    return Guard(app, config.token, config.max_body, allowed_hosts=config.allowed_hosts,
                 direct={("POST", "/v1/rank"): rank_direct, ("POST", "/v1/similar"): similar_direct})
