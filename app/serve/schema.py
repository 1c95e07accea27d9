"""What the service answers, as pydantic models: the OpenAPI document's response schemas.

The endpoints build their JSON directly (these models are not run on the hot path);
tests check every real answer against them (``extra="forbid"``), so the document and
the bytes cannot drift apart. ``rank`` is 1-based everywhere (1 = best); ``index`` and
``choice`` are 0-based positions in the request's ``candidates``.
"""
from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class _Out(BaseModel):
    model_config = ConfigDict(extra="forbid")


class FieldError(_Out):
    loc: list[str | int] = Field(description="where in the request: 'body', 'path' or 'query', then the field")
    msg: str
    type: str


class ErrorBody(_Out):
    """Every refusal, whatever its status."""

    detail: str = Field(description="one line: what is wrong and, where there is one, how to fix it")
    code: str = Field(description="stable machine-readable reason (unknown_entity, invalid_request, ...)")
    did_you_mean: list[str] = Field(description="the closest known names (may be empty)")
    errors: list[FieldError] = Field(description="the refused fields of an invalid_request (empty otherwise)")


class Health(_Out):
    status: Literal["ok"]


class ModelState(_Out):
    status: Literal["ok", "unavailable"]
    version: str | None = None
    detail: str | None = None


class KGState(_Out):
    status: Literal["ok", "unavailable"]
    kg: str | None = None
    detail: str | None = None


class Readiness(_Out):
    ready: bool
    store: str = Field(description="'ok', or why the store cannot be read")
    models: dict[str, ModelState]
    kg: KGState | None = Field(description="null when the service runs without a KG")


class VersionInfo(_Out):
    version: str
    seq: int
    dim: int
    entities: int
    bytes: int
    source: str
    origin: dict[str, Any] | None = Field(description="who made it: an export, or the import that re-makes it")
    input_hash: str | None = None
    code_hash: str | None = None
    params: Any = None
    alias: Any = None
    problem: str | None = Field(None, description="set when the table's footer cannot be read")


class ModelInfo(_Out):
    model: str
    current: str
    latest: str
    versions: list[VersionInfo]


class ModelList(_Out):
    models: list[ModelInfo]


class EntityVector(_Out):
    model: str
    version: str
    entity: str
    rows: list[str] = Field(description="the raw rows the name stands for")
    kind: str
    dim: int
    vector: list[float]


class Neighbour(_Out):
    rank: int = Field(description="1-based")
    name: str
    score: float = Field(description="cosine")
    z: float


class SimilarAnswer(_Out):
    model: str
    version: str
    entity: str | None
    rows: list[str] | None
    kind: str | None
    results: list[Neighbour]


class Ranked(_Out):
    index: int = Field(description="0-based position in candidates")
    candidate: str
    score: float | None = Field(description="cosine to the query (the scorer `context`: minus the predicted walk "
                                            "to the query, metres); null: the model lacks the candidate")
    rank: int = Field(description="1-based; equal scores share a rank")


class Ranking(_Out):
    query: str
    query_known: bool
    choice: int | None = Field(description="0-based position of the chosen candidate; null without candidates")
    ranked: list[Ranked]


class RankAnswer(Ranking):
    model: str
    version: str


class RankBatchAnswer(_Out):
    model: str
    version: str
    results: list[Ranking]


class OutLink(_Out):
    tail: str
    weight: float
    support: int
    p_tail: float
    split: str


class InLink(_Out):
    head: str
    weight: float
    support: int
    p_tail: float
    split: str


class KGEntity(_Out):
    entity: str
    kind: str
    degree: int
    kg: str
    outgoing: dict[str, list[OutLink]]
    incoming: dict[str, list[InLink]]


class Triple(_Out):
    head: str
    relation: str
    tail: str
    weight: float
    support: int
    p_tail: float
    split: str


class TriplePage(_Out):
    kg: str
    filters: dict[str, str]
    triples: list[Triple]
    next_cursor: str | None


def refusals(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI ``responses`` for ``statuses``, each the one error body, with what it means here."""
    return {status: {"model": ErrorBody, "description": REFUSALS[status]} for status in statuses}


#: What each refusal status means (the descriptions of the OpenAPI document).
REFUSALS: dict[int, str] = {
    400: "the Host header is not one this service answers to (host_not_allowed)",
    401: "the service has a token and the request did not send it (unauthorized)",
    404: "an unknown model, version, entity, relation or split; did_you_mean names the closest",
    410: "a cursor of a knowledge graph rebuilt since (stale_cursor)",
    413: "the body is over the limit (body_too_large)",
    422: "the request does not fit the schema (invalid_request, with errors) or a limit (k_too_large, ...)",
    503: "the store, the model's table or the KG cannot be served now (the detail says why and how to fix it)",
}
