"""Navigation proper: scene environments and grids, tasks with their success rules,
the agents of Algorithm 1 and its baselines, episode metrics, type-to-type geodesics."""
