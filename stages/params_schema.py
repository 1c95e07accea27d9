"""The params of the project, derived from the config dataclasses that own each key.

:class:`Params` names the sections; each section is the config dataclass of the code
that reads it, and each of its fields (``kg.params.setting``) carries the key's type,
default, range or choices and doc line. From these the module derives

- :data:`SCHEMA`, the schema the engine checks params against before any stage runs
  (``[tool.pipeline] params-schema``; an unknown key fails there, with a did-you-mean),
- :func:`default_params`, the params a project starts from (tests build theirs from it),
- :func:`render_params_yaml`, params.yaml with its comments; ``python -m
  stages.params_schema --write`` writes it and its copy ``stages/params.default.yaml``
  (the ``pipeline init`` template), and a test checks that both equal the rendering.

Every integer has both bounds (a test checks): past them a value is either meaningless
or more than a machine holds (a walk count sizes the walk array before any check of
memory could run), so it fails here, not as a traceback inside a library.
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import types
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from kg.graph.config import KGConfig
from kg.params import SEED, as_params, field_types, param_fields, plain_value, section, setting
from kg.relations.config import ExtractOptions
from kg.sources.config import DataConfig
from models.context.spec import ContextConfig
from models.deepwalk.config import DeepWalkConfig
from models.kge.config import TrainConfig
from models.kge.zoo import KgeSpec, check_kge
from models.spatial.config import SpatialConfig
from models.store.config import ExportConfig
from nav_eval.config import NavConfig
from nav_eval.report.config import ReportConfig
from nav_eval.sight.config import SightConfig
from pipeline.schema import Any_, Bool, Choice, Field, Float, Int, List, OneOf, Section, Str
from stages.trained import BenchConfig

ROOT = Path(__file__).resolve().parents[1]
#: params.yaml and the template ``pipeline init`` copies: both the rendering of :class:`Params`
PARAMS_FILES = (ROOT / "params.yaml", ROOT / "stages" / "params.default.yaml")

#: a one-line doc stands beside its key (from this column on) when the line fits LINE_WIDTH
INLINE_COLUMN = 28
LINE_WIDTH = 100
HEADER = """\
# Every hyper-parameter of the pipeline, with the paper's values as defaults.
# Override any key on the command line: `pipeline run all -P deepwalk.dim=32`.
# Each stage declares which top-level sections it reads (stages/registry.py);
# changing a key only makes the stages that read it stale.
# Generated from the config dataclasses (stages/params_schema.py): edit them, then run
# `python -m stages.params_schema --write`.
"""


@dataclass(frozen=True)
class Params:
    seed: int = setting(SEED, "Global seed (the paper: \"Random Seed: 33\"). Used by every stochastic stage.",
                        min=0, max=2**32 - 1)
    data: DataConfig = section(DataConfig, "")
    extract: ExtractOptions = section(ExtractOptions, "")
    kg: KGConfig = section(KGConfig, "")
    deepwalk: DeepWalkConfig = section(DeepWalkConfig, "")
    analogy: TrainConfig = section(
        TrainConfig, "Defaults = the tuned protocol (models.kge.presets \"thor_u\"): on RoboCSE's THOR_U\n"
        "it gives test MRR 0.754 / Hits@10 0.913 (5 seeds) vs 0.602 / 0.842 for the paper's\n"
        "softplus protocol (preset \"robocse\": loss softplus, negatives 50, l2 1e-4); on the\n"
        "project KG (iTHOR train scenes) 0.316 vs 0.243 (3 seeds).")
    kge: KgeSpec = section(
        KgeSpec, "More knowledge-graph embeddings beside ANALOGY (stage train_analogy, section `analogy`):\n"
        "stage train_kge trains each of `models` on the same train-scene KG and link-prediction\n"
        "split into artifacts/models/kge/<name>/, export stores it as <name> and nav_eval\n"
        "scores it like the others (README, \"Model families\").")
    spatial: SpatialConfig = section(
        SpatialConfig, "Object-type vectors fitted to how far apart the types are in the training scenes\n"
        "(kg.scene_splits): per scene the minimum distance between two types' instances,\n"
        "averaged over the scenes they share (models/spatial/).")
    context: ContextConfig = section(
        ContextConfig, "The contextual sub-goal prior (models/context/, stage train_context): boosted trees\n"
        "scoring a visible candidate instance for a query type from what the agent has seen\n"
        "in this episode, trained on decision points of the training scenes (kg.scene_splits).")
    export: ExportConfig = section(ExportConfig, "")
    sight: SightConfig = section(SightConfig, "")
    nav: NavConfig = section(NavConfig, "")
    report: ReportConfig = section(ReportConfig, "")
    bench: BenchConfig = section(BenchConfig, "")


@dataclass(frozen=True)
class _KgeSection(Section):
    """The ``kge`` section: its fields, then the backend's models and their keyword
    arguments (models.kge.zoo.check_kge; imports PyKEEN only for backend pykeen)."""

    def _check(self, value: Any, key: str) -> list[str]:
        return super()._check(value, key) or check_kge(value)


def schema_of(kind: type) -> Section:
    """The schema of a config dataclass: one field per params key of it."""
    hints = field_types(kind)
    fields = {f.name: _field(hints[f.name], dict(f.metadata)) for f in param_fields(kind)}
    return _KgeSection(fields) if kind is KgeSpec else Section(fields)


def _field(annotation: Any, rules: dict[str, Any]) -> Field:
    args = typing.get_args(annotation)
    if _is_union(annotation):
        options = [a for a in args if a is not type(None)]
        nullable = len(options) < len(args)
        if len(options) == 1:
            return _field(options[0], {**rules, "nullable": nullable or rules.get("nullable", False)})
        return OneOf(*(_field(o, {**rules, "nullable": False}) for o in options), nullable=nullable)
    nullable = bool(rules.get("nullable", False))
    doc = str(rules.get("doc", ""))
    if rules.get("any"):
        return Any_(nullable=nullable, doc=doc)
    if dataclasses.is_dataclass(annotation) and isinstance(annotation, type):
        return schema_of(annotation)
    if annotation is bool:
        return Bool(nullable=nullable, doc=doc)
    if annotation is int:
        return Int(min=rules.get("min"), max=rules.get("max"), nullable=nullable, doc=doc)
    if annotation is float:
        return Float(min=rules.get("min"), max=rules.get("max"), min_open=bool(rules.get("min_open", False)),
                     nullable=nullable, doc=doc)
    if annotation is str:
        if "choices" in rules:
            return Choice(*rules["choices"], nullable=nullable, doc=doc)
        return Str(nullable=nullable, doc=doc)
    if typing.get_origin(annotation) is tuple:
        return List(_field(args[0], dict(rules.get("item", {}))), min_len=int(rules.get("min_len", 0)),
                    unique=bool(rules.get("unique", False)), nullable=nullable, doc=doc)
    raise TypeError(f"no params field for the annotation {annotation!r}")


def _is_union(annotation: Any) -> bool:
    return typing.get_origin(annotation) in (typing.Union, types.UnionType)


SCHEMA = schema_of(Params)


def default_params() -> dict[str, Any]:
    """The default params, as params.yaml holds them (a fresh copy each call)."""
    return as_params(Params())


def render_params_yaml() -> str:
    """params.yaml: every key at its default, each under its doc line(s)."""
    lines = HEADER.splitlines()
    _render(Params(), 0, lines)
    return "\n".join(lines) + "\n"


def _render(config: Any, indent: int, lines: list[str]) -> None:
    pad = " " * indent
    for f in param_fields(type(config)):
        value = getattr(config, f.name)
        doc = str(f.metadata.get("doc", ""))
        if indent == 0:
            lines.append("")
        if dataclasses.is_dataclass(value):
            lines.extend(f"{pad}# {line}".rstrip() for line in doc.splitlines())
            lines.append(f"{pad}{f.name}:")
            _render(value, indent + 2, lines)
            continue
        entry = f"{pad}{f.name}: {_scalar(value)}"
        inline = f"{entry:<{INLINE_COLUMN}}  # {doc}" if doc else entry
        if "\n" not in doc and len(inline) <= LINE_WIDTH:
            lines.append(inline)
        else:
            lines.extend(f"{pad}# {line}".rstrip() for line in doc.splitlines())
            lines.append(entry)


def _scalar(value: Any) -> str:
    import yaml

    plain = plain_value(value)
    text = yaml.safe_dump(plain, default_flow_style=True, width=10_000, sort_keys=False)
    return text.removesuffix("\n").removesuffix("\n...")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m stages.params_schema",
                                     description="Write params.yaml and stages/params.default.yaml from the config "
                                                 "dataclasses, or check that they are current.")
    parser.add_argument("--write", action="store_true", help="write both files (default: check them)")
    args = parser.parse_args(argv)
    text = render_params_yaml()
    stale = [p for p in PARAMS_FILES if not p.is_file() or p.read_text(encoding="utf-8") != text]
    if args.write:
        for path in stale:
            path.write_text(text, encoding="utf-8")
            print(f"wrote {path.relative_to(ROOT)}")
        return 0
    for path in stale:
        print(f"{path.relative_to(ROOT)} is not the rendering of the config dataclasses: run "
              "`python -m stages.params_schema --write`", file=sys.stderr)
    return 1 if stale else 0


if __name__ == "__main__":
    raise SystemExit(main())
