"""Stage `build_kg` (thin glue; the logic lives in kg/, models/, nav_eval/)."""
from pipeline.stage import StageContext, StageNotImplemented


def run(ctx: StageContext) -> None:
    raise StageNotImplemented("stage 'build_kg' is not implemented yet")
