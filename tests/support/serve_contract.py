"""Every answer of `pipeline serve` checked against what its OpenAPI document declares.

:class:`Contract` reads the app's routes (the objects the document is generated
from): per route and method, the statuses it declares and each status's response
model. :meth:`Contract.check` (an httpx response hook) asserts that a response's status
is declared for its route, that its body validates against the declared model
(``extra="forbid"``: no undeclared field), and that every refusal is the one error body
with printable text only.
"""
from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import httpx
from pydantic import TypeAdapter

from app.serve.schema import ErrorBody

#: Statuses the guard may answer on any route (Host, token, body size), with the error body.
GUARD_STATUSES = {400, 401, 413}
#: Statuses an unmatched path answers (the error body).
NO_ROUTE = {404, 405}


def strict_json(raw: bytes) -> Any:
    """``raw`` as JSON, refusing what JSON does not have (NaN, Infinity)."""
    def refuse(token: str) -> Any:
        raise ValueError(f"not JSON: {token}")

    return json.loads(raw.decode("utf-8"), parse_constant=refuse)


def printable_strings(value: Any) -> bool:
    if isinstance(value, str):
        return value.isprintable()
    if isinstance(value, dict):
        return all(printable_strings(k) and printable_strings(v) for k, v in value.items())
    if isinstance(value, list):
        return all(printable_strings(v) for v in value)
    return True


@dataclass
class Route:
    route: Any
    statuses: dict[int, Any]


@dataclass
class Contract:
    routes: list[Route]
    seen: Counter[tuple[str, str, int]] = field(default_factory=Counter)

    @classmethod
    def of(cls, guard: Any) -> Contract:
        from fastapi.routing import APIRoute

        routes = []
        for r in guard.app.routes:
            if not isinstance(r, APIRoute) or not r.include_in_schema:
                continue
            statuses: dict[int, Any] = {200: r.response_model}
            for status, spec in r.responses.items():
                statuses[int(status)] = spec.get("model")
            routes.append(Route(r, statuses))
        return cls(routes)

    def route_of(self, method: str, path: str) -> Route | None:
        for r in self.routes:
            if method in r.route.methods and r.route.path_regex.match(path):
                return r
        return None

    def check(self, response: httpx.Response) -> None:
        response.read()
        method, path, status = response.request.method, response.request.url.path, response.status_code
        route = self.route_of(method, path)
        if route is None:
            if path.startswith("/docs") or path == "/openapi.json":
                return
            assert status in NO_ROUTE | GUARD_STATUSES, (method, path, status)
            model: Any = ErrorBody
        else:
            assert status in route.statuses or status in GUARD_STATUSES, \
                f"{method} {route.route.path} answered {status}, not declared ({sorted(route.statuses)})"
            model = route.statuses.get(status, ErrorBody)
            self.seen[(method, route.route.path, status)] += 1
        if status == 304:
            assert response.content == b""
            return
        body = strict_json(response.content)
        assert model is not None, (method, path, status)
        TypeAdapter(model).validate_python(body)
        if status >= 400 and model is ErrorBody:
            assert printable_strings(body), f"unprintable text in {body!r}"
