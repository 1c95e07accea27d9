"""The `kge` params section: which trainer (`backend`), which models, their hyper-parameters.

Light on purpose (no torch, no PyKEEN at import): the params schema
(stages/params_schema.py) runs :func:`check_kge`, so that an unknown model or keyword
fails before any stage runs. PyKEEN itself is
imported only to check a ``backend: pykeen`` section (:func:`check_kge`) and to train
(:mod:`models.kge.pykeen_backend`).
"""
from __future__ import annotations

import inspect
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from kg.errors import InputError
from kg.params import from_section, section, setting

BACKENDS = ("native", "pykeen")
PYKEEN_EXTRA = "pip install 'spatial-embeddings[pykeen]'"
#: Keywords of a PyKEEN model's class that train_kge sets itself (the KG, the seed).
OWN_KEYWORDS = frozenset({"triples_factory", "random_seed"})
OPTIMIZERS = ("adam", "adagrad")
TRAINING_LOOPS = ("slcwa", "lcwa")


@dataclass(frozen=True)
class PykeenSettings:
    """``kge.pykeen``: one training protocol for every model of ``kge.models``."""

    epochs: int = setting(50, "", min=1, max=100_000)
    batch_size: int = setting(256, "", min=1, max=1 << 20)
    lr: float = setting(0.01, "", min=0.0, min_open=True)
    optimizer: str = setting("adam", "adam | adagrad", choices=OPTIMIZERS)
    training_loop: str = setting("slcwa", "slcwa (negative sampling) | lcwa (1-vs-all)", choices=TRAINING_LOOPS)
    negatives: int = setting(10, "slcwa: corruptions per positive (PyKEEN's basic sampler)", min=1, max=10_000)
    embedding_dim: int = setting(64, "every model's embedding_dim (complex models: complex coordinates)",
                                 min=1, max=4096)
    threads: int = setting(1, "torch CPU threads while training", min=1, max=256)
    model_kwargs: Mapping[str, Mapping[str, Any]] = setting(
        {}, "Keyword arguments of a model's PyKEEN class, by model (override embedding_dim),\n"
        "checked against the class before any stage runs: "
        "-P 'kge.pykeen.model_kwargs={rotate: {embedding_dim: 32}}'.", any=True)

    def kwargs_for(self, model: str, accepted: frozenset[str]) -> dict[str, Any]:
        """The keyword arguments ``model``'s class gets: ``embedding_dim`` where it takes one, then its own."""
        base: dict[str, Any] = {"embedding_dim": self.embedding_dim} if "embedding_dim" in accepted else {}
        return {**base, **dict(self.model_kwargs.get(model, {}) or {})}

    def to_dict(self) -> dict[str, Any]:
        return {"epochs": self.epochs, "batch_size": self.batch_size, "lr": self.lr, "optimizer": self.optimizer,
                "training_loop": self.training_loop, "negatives": self.negatives,
                "embedding_dim": self.embedding_dim, "threads": self.threads,
                "model_kwargs": {k: dict(v or {}) for k, v in sorted(self.model_kwargs.items())}}


@dataclass(frozen=True)
class KgeSpec:
    """The ``kge`` section."""

    backend: str = setting(
        "native", "native: the project's own trainer, whose one model is ANALOGY (`models` stays []) |\n"
        "pykeen: the optional extra (pip install 'spatial-embeddings[pykeen]').", choices=BACKENDS)
    models: tuple[str, ...] = setting(
        (), "PyKEEN model names as its model_resolver writes them: transe, rotate, complex,\n"
        "distmult, tucker, quate, ... (pipeline run all -P kge.backend=pykeen -P 'kge.models=[transe,rotate]').",
        unique=True)
    pykeen: PykeenSettings = section(
        PykeenSettings, "PyKEEN's training, the same for every model: fixed epochs (no early stopping), seeded.")


def kge_spec(section: Mapping[str, Any]) -> KgeSpec:
    """The checked ``kge`` section; a violation is one InputError naming its key."""
    errors = check_kge(section)
    if errors:
        raise InputError("; ".join(errors))
    return _spec(section)


def _spec(values: Mapping[str, Any]) -> KgeSpec:
    return from_section(KgeSpec, values, "kge")


def require_pykeen() -> Any:
    """PyKEEN's model resolver, or an InputError naming the extra that brings it."""
    try:
        from pykeen.models import model_resolver
    except ImportError:
        raise InputError(f"kge.backend: pykeen needs the optional extra: {PYKEEN_EXTRA}") from None
    return model_resolver


def model_keywords(cls: type) -> frozenset[str]:
    """The keyword arguments ``cls(...)`` accepts: the named parameters of each ``__init__``
    up the class hierarchy, as long as each passes ``**kwargs`` on."""
    names: set[str] = set()
    for klass in cls.__mro__:
        init = klass.__dict__.get("__init__")
        if init is None:
            continue
        params = inspect.signature(init).parameters.values()
        names.update(p.name for p in params if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name != "self")
        if not any(p.kind == p.VAR_KEYWORD for p in params):
            break
    return frozenset(names)


def resolve_model(name: str, key: str) -> type:
    """The PyKEEN model class of ``name`` (its resolver's normalised name), or an InputError naming ``key``."""
    import difflib

    resolver = require_pykeen()
    known = sorted(resolver.lookup_dict)
    if name in resolver.lookup_dict:
        return resolver.lookup_dict[name]
    norm = resolver.normalize(name)
    if norm in resolver.lookup_dict:
        raise InputError(f"{key}: write PyKEEN's name {norm!r} for {name!r} (the name the vectors are stored as)")
    close = difflib.get_close_matches(norm, known, n=3, cutoff=0.6)
    hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
    raise InputError(f"{key}: unknown PyKEEN model {name!r}{hint}; PyKEEN has: {', '.join(known)}")


def check_kge(section: Mapping[str, Any]) -> list[str]:
    """Every violation of the ``kge`` section beyond its types (which the schema checks):
    the backend's models, and each model's keyword arguments. One message per key."""
    backend = section.get("backend")
    models = list(section.get("models") or [])
    kwargs = dict((section.get("pykeen") or {}).get("model_kwargs") or {})
    errors: list[str] = []
    for name, given in kwargs.items():
        if name not in models:
            errors.append(f"kge.pykeen.model_kwargs.{name}: {name!r} is not in kge.models {models}")
        elif not isinstance(given, Mapping):
            errors.append(f"kge.pykeen.model_kwargs.{name}: expected a mapping of keyword arguments, got {given!r}")
    if not models:
        return errors
    if backend == "native":
        return [*errors, "kge.models: the native backend trains ANALOGY only (stage train_analogy, params "
                         "`analogy`); the models of this list need -P kge.backend=pykeen"]
    if backend != "pykeen":
        return errors  # the schema names the bad backend
    try:
        require_pykeen()
    except InputError as exc:
        return [*errors, str(exc)]
    for i, name in enumerate(models):
        try:
            cls = resolve_model(str(name), f"kge.models[{i}]")
        except InputError as exc:
            errors.append(str(exc))
            continue
        accepted = model_keywords(cls) - OWN_KEYWORDS
        for kw in (kwargs.get(name) or {}) if isinstance(kwargs.get(name), Mapping) else ():
            if kw not in accepted:
                errors.append(f"kge.pykeen.model_kwargs.{name}.{kw}: not a keyword of PyKEEN's {cls.__name__} "
                              f"(it takes: {', '.join(sorted(accepted))})")
    return errors

