"""The paper's future-work tasks: multi-object and sequential search, their priors and
their evaluation."""
