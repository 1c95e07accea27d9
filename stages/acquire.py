"""Stage `acquire` (thin glue; the logic lives in kg/, models/, nav_eval/)."""
from pipeline.stage import StageContext, StageNotImplemented


def run(ctx: StageContext) -> None:
    raise StageNotImplemented("stage 'acquire' is not implemented yet")
