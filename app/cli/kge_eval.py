"""`pipeline kge-eval`: train a KG embedding on any OpenKE folder and print filtered test metrics.

    pipeline kge-eval --openke ../shared/data/robocse_thor_u --preset thor_u -P filter_splits=[gt]

Settings: the ``analogy:`` section of params.yaml (``--params``, default
``./params.yaml`` when present) and its top-level ``seed``; ``--preset NAME``
replaces that section with a named preset (:mod:`models.kge.presets`); then each
``-P key=value`` (``dim=200`` or ``analogy.dim=200``; values parsed as YAML).
Prints one JSON line: mrr, hits@1, hits@3, hits@10 (filtered, test split), the
seconds taken and the settings.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click
import yaml

MODELS = ("analogy",)


def _settings(params_file: Path | None, overrides: tuple[str, ...]) -> tuple[dict[str, Any], dict[str, Any]]:
    section: dict[str, Any] = {}
    seed = None
    path = params_file if params_file is not None else Path("params.yaml")
    if path.exists():
        try:
            loaded = yaml.safe_load(path.read_text(encoding="utf-8")) or {}
        except yaml.YAMLError as exc:
            raise click.ClickException(f"{path}: invalid YAML: {exc}") from None
        section = dict(loaded.get("analogy") or {})
        seed = loaded.get("seed")
    elif params_file is not None:
        raise click.ClickException(f"{path}: file not found")
    extra: dict[str, Any] = {} if seed is None else {"seed": seed}
    for item in overrides:
        key, sep, raw = item.partition("=")
        key = key.strip().removeprefix("analogy.")
        if not sep or not key:
            raise click.BadParameter(f"{item!r}: expected KEY=VALUE, e.g. -P dim=200", param_hint="-P")
        try:
            extra[key] = yaml.safe_load(raw) if raw.strip() else None
        except yaml.YAMLError as exc:
            raise click.BadParameter(f"{item!r}: invalid YAML value: {exc}", param_hint="-P") from None
    return section, extra


@click.command("kge-eval")
@click.option("--openke", "folder", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="OpenKE folder: entity2id, relation2id, train2id, valid2id, test2id (gt2id optional).")
@click.option("--model", type=click.Choice(MODELS), default="analogy", show_default=True)
@click.option("--preset", default=None, help="Named settings from models.kge.presets (robocse, thor_u).")
@click.option("--params", "params_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="params.yaml whose analogy section gives the defaults (default ./params.yaml if present).")
@click.option("-P", "overrides", multiple=True, metavar="KEY=VALUE", help="Override a setting (repeatable).")
@click.option("--progress/--no-progress", default=False, help="Per-epoch progress bar on stderr.")
def kge_eval(folder: Path, model: str, preset: str | None, params_file: Path | None, overrides: tuple[str, ...],
             progress: bool) -> None:
    """Train on train2id, early-stop on valid2id, print filtered test metrics as one JSON line."""
    from kg.openke import OpenKEFormatError, read_openke
    from models.kge.data import TripleSplits
    from models.kge.experiment import make_config, run_experiment

    section, extra = _settings(params_file, overrides)
    if "filter_splits" not in extra and (folder / "gt2id.txt").is_file():
        # RoboCSE's protocol: a KB that ships its full ground truth is filtered with it
        # (the JSON line's settings say which filter was used; -P filter_splits=... overrides).
        extra["filter_splits"] = ["gt"]
        click.echo(f"kge-eval: filtering with {folder / 'gt2id.txt'} (all ground truth)", err=True)
    if preset:
        section = {}  # a preset replaces the params.yaml section (the seed and -P still apply)
    try:
        config = make_config(section, preset_name=preset, **extra)
    except (KeyError, ValueError) as exc:
        raise click.ClickException(str(exc).strip("'\"")) from None
    try:
        data = TripleSplits.from_openke(read_openke(folder))
    except (OpenKEFormatError, ValueError) as exc:
        raise click.ClickException(str(exc)) from None
    if "test" not in data.splits or len(data.splits["test"]) == 0:
        raise click.ClickException(f"{folder}: no test2id.txt (or it is empty): nothing to evaluate")
    try:
        exp = run_experiment(data, config, progress=progress)
    except KeyError as exc:
        raise click.ClickException(str(exc).strip("'\"")) from None
    out = {"model": model, "openke": str(folder), **exp.summary(), "settings": config.to_dict()}
    click.echo(json.dumps(out))
