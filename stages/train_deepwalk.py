"""Stage `train_deepwalk` (thin glue; the logic lives in kg/, models/, nav_eval/)."""
from pipeline.stage import StageContext, StageNotImplemented


def run(ctx: StageContext) -> None:
    raise StageNotImplemented("stage 'train_deepwalk' is not implemented yet")
