"""The service's one error type and its one error body.

Every refusal of the service (an unknown model or entity, a limit passed, a table
that fails its check, a body that does not fit the schema, a host or token refused,
a connection over the cap) answers the same JSON shape, :func:`error_body`::

    {"detail": message, "code": code, "did_you_mean": [...], "errors": [{"loc", "msg", "type"}]}

``errors`` lists the fields a 422 ``invalid_request`` refused (empty otherwise); no
part of the body repeats a request's input except through :func:`printable` (names
quoted with ``repr``, so a control character or a lone surrogate comes back escaped).
"""
from __future__ import annotations

import difflib
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any

#: Characters of one echoed word kept in a message (the rest is cut, with an ellipsis).
MAX_ECHO = 80


def printable(text: str, limit: int = MAX_ECHO) -> str:
    """``text`` safe to send back: unprintable characters (controls, lone surrogates)
    escaped as ``repr`` escapes them, and at most ``limit`` characters kept."""
    out = text if text.isprintable() else repr(text)[1:-1]
    return out if len(out) <= limit else out[: limit - 1] + "…"


def error_body(code: str, detail: str, did_you_mean: Iterable[str] = (),
               errors: Sequence[Mapping[str, Any]] = ()) -> dict[str, Any]:
    """The one error body (docs/CONTRACTS.md, "HTTP service")."""
    return {"detail": detail, "code": code, "did_you_mean": list(did_you_mean), "errors": [dict(e) for e in errors]}


class ServiceError(Exception):
    """A request the service refuses (``status`` 4xx) or cannot answer now (503)."""

    def __init__(self, status: int, code: str, message: str, did_you_mean: Iterable[str] = (),
                 errors: Sequence[Mapping[str, Any]] = ()):
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.did_you_mean = list(did_you_mean)
        self.errors = list(errors)

    def body(self) -> dict[str, Any]:
        return error_body(self.code, self.message, self.did_you_mean, self.errors)


def invalid_request(errors: Iterable[Mapping[str, Any]], where: str = "body") -> ServiceError:
    """A 422 for pydantic's (or FastAPI's) field errors: each error's place and message,
    never the input it refused (which may be unprintable or huge)."""
    fields = []
    for e in errors:
        loc: list[str | int] = [where] if where else []
        loc += [part if isinstance(part, int) else printable(str(part)) for part in e.get("loc", ())]
        fields.append({"loc": loc, "msg": printable(str(e.get("msg", "")), 200), "type": str(e.get("type", ""))})
    if not fields:
        fields = [{"loc": [where], "msg": "invalid request", "type": "invalid"}]
    first = fields[0]
    place = ".".join(str(p) for p in first["loc"])
    more = f" (and {len(fields) - 1} more)" if len(fields) > 1 else ""
    return ServiceError(422, "invalid_request", f"{place}: {first['msg']}{more}", errors=fields)


def close_matches(word: str, choices: Iterable[str], key: Callable[[str], str] = str.casefold) -> list[str]:
    """Up to 3 of ``choices`` closest to ``word`` (compared by ``key``), best first."""
    by_key: dict[str, str] = {}
    for choice in choices:
        by_key.setdefault(key(choice), choice)
    return [by_key[k] for k in difflib.get_close_matches(key(word), list(by_key), n=3, cutoff=0.6)]


def not_found(code: str, what: str, word: str, choices: Iterable[str], key: Callable[[str], str] = str.casefold,
              listing: int = 0, where: str = "") -> ServiceError:
    """A 404 for ``word`` (a ``what`` of ``where``), naming up to ``listing`` of the known
    ``choices`` and the closest ones."""
    known = sorted(choices)
    hints = close_matches(word, known, key)
    message = f"no {what} {word!r}" + (f" in {where}" if where else "")
    if listing and known:
        shown = ", ".join(known[:listing]) + (", ..." if len(known) > listing else "")
        message += f" (known: {shown})"
    if hints:
        message += f"; did you mean {' or '.join(repr(h) for h in hints)}?"
    return ServiceError(404, code, message, hints)
