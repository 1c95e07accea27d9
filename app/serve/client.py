"""A small client of `pipeline serve`, standard library only (no FastAPI, no numpy needed).

::

    from app.serve.client import EmbeddingClient

    with EmbeddingClient("http://127.0.0.1:8765") as client:
        client.rank("deepwalk", "Apple", ["Fridge", "Sofa", "CounterTop"])["choice"]   # 0
        client.similar("deepwalk", "Fridge", k=5)["results"]
        client.vector("deepwalk", "Apple")                                          # [floats]
        client.kg_entity("DiningTable")["incoming"]["on"]                           # what sits on it
        for triple in client.triples(relation="on", tail="DiningTable"): ...        # every page

One keep-alive connection per client (not shared between threads). A refusal of the
service is a :class:`ServiceError` with its HTTP status, code, message, did-you-mean and
(for a 422 ``invalid_request``) the refused fields. ``rank`` in every answer is 1-based
(1 = best); ``index`` and ``choice`` are 0-based positions in the candidates sent.
"""
from __future__ import annotations

import http.client
import json
from collections.abc import Iterator, Mapping, Sequence
from typing import Any
from urllib.parse import quote, urlencode, urlsplit

DEFAULT_URL = "http://127.0.0.1:8765"


class ServiceError(Exception):
    """What the service answered instead of a result (or that it could not be reached: status 0)."""

    def __init__(self, status: int, message: str, code: str = "", did_you_mean: Sequence[str] = (),
                 body: Any = None, errors: Sequence[dict[str, Any]] = ()):
        super().__init__(message)
        self.body = body
        self.status = status
        self.code = code
        self.message = message
        self.did_you_mean = list(did_you_mean)
        #: The refused fields of a 422 ``invalid_request``: ``{"loc", "msg", "type"}`` each.
        self.errors = list(errors)


class EmbeddingClient:
    def __init__(self, url: str = DEFAULT_URL, token: str | None = None, timeout: float = 10.0):
        parts = urlsplit(url)
        if parts.scheme not in ("http", "https") or not parts.hostname:
            raise ValueError(f"not an http(s) URL: {url!r}")
        self.url = url.rstrip("/")
        self._scheme, self._host, self._port = parts.scheme, parts.hostname, parts.port
        self._prefix = parts.path.rstrip("/")
        self._headers = {"Accept": "application/json"}
        if token:
            self._headers["Authorization"] = f"Bearer {token}"
        self.timeout = timeout
        self._conn: http.client.HTTPConnection | None = None

    # -- plumbing
    def _connection(self) -> http.client.HTTPConnection:
        if self._conn is None:
            kind = http.client.HTTPSConnection if self._scheme == "https" else http.client.HTTPConnection
            self._conn = kind(self._host, self._port, timeout=self.timeout)
        return self._conn

    def close(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def __enter__(self) -> EmbeddingClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def request(self, method: str, path: str, body: dict[str, Any] | None = None) -> Any:
        """One request (retried once on a fresh connection if the kept one was closed: every call is read-only)."""
        data = json.dumps(body).encode() if body is not None else None
        headers = dict(self._headers, **({"Content-Type": "application/json"} if data is not None else {}))
        for attempt in (1, 2):
            conn = self._connection()
            try:
                conn.request(method, self._prefix + path, body=data, headers=headers)
                response = conn.getresponse()
                payload = response.read()
                break
            except (http.client.RemoteDisconnected, BrokenPipeError, ConnectionResetError) as exc:
                self.close()
                if attempt == 2:
                    raise ServiceError(0, f"{self.url}: connection lost ({exc})") from None
            except OSError as exc:
                self.close()
                raise ServiceError(0, f"{self.url}: cannot reach the service ({exc})") from None
        try:
            decoded = json.loads(payload) if payload else None
        except ValueError:
            decoded = None
        if response.status != 200:
            if isinstance(decoded, dict) and isinstance(decoded.get("detail"), str):
                raise ServiceError(response.status, decoded["detail"], str(decoded.get("code", "")),
                                   decoded.get("did_you_mean") or (), decoded, decoded.get("errors") or ())
            raise ServiceError(response.status, f"HTTP {response.status} {response.reason}", body=decoded)
        return decoded

    # -- the endpoints
    def models(self) -> list[dict[str, Any]]:
        models: list[dict[str, Any]] = self.request("GET", "/v1/models")["models"]
        return models

    def entity(self, model: str, entity: str, version: str = "current") -> dict[str, Any]:
        """``GET /v1/models/{model}/{version}/entities/{entity}``: the vector and its metadata."""
        path = f"/v1/models/{quote(model, safe='')}/{quote(version, safe='')}/entities/{quote(entity, safe='')}"
        answer: dict[str, Any] = self.request("GET", path)
        return answer

    def vector(self, model: str, entity: str, version: str = "current") -> list[float]:
        vector: list[float] = self.entity(model, entity, version)["vector"]
        return vector

    def similar(self, model: str, entity: str | None = None, *, vector: Sequence[float] | None = None, k: int = 10,
                kind: str | None = None, version: str = "current") -> dict[str, Any]:
        body: dict[str, Any] = {"model": model, "version": version, "k": k}
        if entity is not None:
            body["entity"] = entity
        if vector is not None:
            body["vector"] = [float(v) for v in vector]
        if kind is not None:
            body["kind"] = kind
        answer: dict[str, Any] = self.request("POST", "/v1/similar", body)
        return answer

    def rank(self, model: str, query: str, candidates: Sequence[str], version: str = "current",
             unknown_query: str = "error", context: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """The candidates ranked as Algorithm 1 ranks sub-goals: send them in your tie order (nearest first).
        With ``context`` (the objects seen, which of them each candidate is, the sub-goal being
        walked to) and ``model="context"``, the contextual scorer ranks them."""
        body: dict[str, Any] = {"model": model, "version": version, "query": query, "candidates": list(candidates),
                                "unknown_query": unknown_query}
        if context is not None:
            body["context"] = dict(context)
        answer: dict[str, Any] = self.request("POST", "/v1/rank", body)
        return answer

    def rank_many(self, model: str, queries: Sequence[tuple[str, Sequence[str]]], version: str = "current",
                  unknown_query: str = "error") -> dict[str, Any]:
        answer: dict[str, Any] = self.request("POST", "/v1/rank", {
            "model": model, "version": version, "unknown_query": unknown_query,
            "queries": [{"query": q, "candidates": list(c)} for q, c in queries]})
        return answer

    def kg_entity(self, entity: str) -> dict[str, Any]:
        answer: dict[str, Any] = self.request("GET", f"/v1/kg/entities/{quote(entity, safe='')}")
        return answer

    def triples_page(self, head: str | None = None, relation: str | None = None, tail: str | None = None,
                     split: str | None = None, limit: int = 100, cursor: str | None = None) -> dict[str, Any]:
        params = {k: v for k, v in (("head", head), ("relation", relation), ("tail", tail), ("split", split),
                                    ("limit", limit), ("cursor", cursor)) if v is not None}
        answer: dict[str, Any] = self.request("GET", f"/v1/kg/triples?{urlencode(params)}")
        return answer

    def triples(self, head: str | None = None, relation: str | None = None, tail: str | None = None,
                split: str | None = None, limit: int = 100) -> Iterator[dict[str, Any]]:
        """Every matching triple, page after page."""
        cursor = None
        while True:
            page = self.triples_page(head, relation, tail, split, limit, cursor)
            yield from page["triples"]
            cursor = page["next_cursor"]
            if cursor is None:
                return

    def health(self) -> bool:
        return self.request("GET", "/healthz").get("status") == "ok"

    def ready(self) -> dict[str, Any]:
        """``GET /readyz``'s state (also when it answers 503)."""
        try:
            answer: dict[str, Any] = self.request("GET", "/readyz")
            return answer
        except ServiceError as exc:
            if exc.status == 503 and isinstance(exc.body, dict):
                return exc.body
            raise
