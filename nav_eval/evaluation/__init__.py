"""The evaluation: episode sampling and play, the single-object plan and its
agents, the contextual prior in Algorithm 1, the mapper seam and the one driver."""
