"""The project template `pipeline init` writes (entry point ``pipeline.templates``):
the commented default params.yaml and a pyproject.toml whose ``[tool.pipeline]``
table names this package's stages, so an installed copy (``pip install .``) runs in
any empty folder. tests/test_install.py keeps both equal to the repository's own.
"""
from __future__ import annotations

from importlib import resources

#: The repository's own [tool.pipeline] table (a test checks they agree).
TOOL_PIPELINE = """\
[tool.pipeline]
stages = "stages.registry:STAGES"
packages = ["stages", "kg", "models", "nav_eval"]
commands = ["app.cli.kge_eval:kge_eval", "app.cli.embeddings:embeddings", "app.cli.serve:serve"]
untracked-packages = ["tqdm", "click"]
params-schema = "stages.params_schema:SCHEMA"
"""

PYPROJECT = f"""\
# A spatial-embeddings project: `pipeline run all` runs the installed stages on the
# params below (params.yaml); outputs go to data/, artifacts/, reports/.
[project]
name = "spatial-embeddings-project"
version = "0"

{TOOL_PIPELINE}"""

GITIGNORE = """\
/data/
/artifacts/
/reports/
/.pipeline/
/pipeline.lock
"""


def project_files() -> dict[str, str]:
    """Relative path -> text of every file a new project needs."""
    params = resources.files("stages").joinpath("params.default.yaml").read_text(encoding="utf-8")
    return {"params.yaml": params, "pyproject.toml": PYPROJECT, ".gitignore": GITIGNORE}
