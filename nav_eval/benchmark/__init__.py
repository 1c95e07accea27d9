"""The benchmark: episode strata, controls (inverted, the fixed-random floor, the
type- and scene-oracle priors, the cooccurrence prior), scene-level statistics with
Holm, and the summary (prior_gain, static_gain, the test / val scene groups)."""
