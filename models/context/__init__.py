"""A contextual sub-goal prior: a learned scorer of one visible candidate *instance*
for a query type, from what the agent has seen in this scene (docs/ARCHITECTURE.md).

- :mod:`models.context.spec`: the typed feature spec (every column named, by group)
  and the training config;
- :mod:`models.context.tables`: what the scorer knows of types, from the training
  scenes only (embedding similarities, the query's related types, room evidence);
- :mod:`models.context.layout`: one scene's objects as the features read them;
- :mod:`models.context.features`: the features of one decision's candidates;
- :mod:`models.context.trees`: the fitted boosted trees as plain arrays (stable
  bytes, fast prediction);
- :mod:`models.context.model`: fitting, the model file and the scorer.
"""
