"""The service's one error type: an HTTP status, a stable code and a message.

Every refusal of the service (an unknown model or entity, a limit passed, a table
that fails its check) is a :class:`ServiceError`; the app turns it into a JSON body
``{"detail": message, "code": code, "did_you_mean": [...]}`` with its status. Request
bodies that are not valid JSON or do not fit the schema are FastAPI's 422.
"""
from __future__ import annotations

import difflib
from collections.abc import Callable, Iterable


class ServiceError(Exception):
    """A request the service refuses (``status`` 4xx) or cannot answer now (503)."""

    def __init__(self, status: int, code: str, message: str, did_you_mean: Iterable[str] = ()):
        super().__init__(message)
        self.status = status
        self.code = code
        self.message = message
        self.did_you_mean = list(did_you_mean)

    def body(self) -> dict[str, object]:
        out: dict[str, object] = {"detail": self.message, "code": self.code}
        if self.did_you_mean:
            out["did_you_mean"] = self.did_you_mean
        return out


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
