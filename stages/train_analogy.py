"""Stage `train_analogy` (thin glue; the logic lives in kg/, models/, nav_eval/)."""
from pipeline.stage import StageContext, StageNotImplemented


def run(ctx: StageContext) -> None:
    raise StageNotImplemented("stage 'train_analogy' is not implemented yet")
