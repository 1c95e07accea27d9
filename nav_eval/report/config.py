"""The ``report`` params section."""
from __future__ import annotations

from dataclasses import dataclass

from kg.params import setting
from nav_eval.choices import PLAYABLE_STRATA, PROTOCOLS


@dataclass(frozen=True)
class ReportConfig:
    example_agent: str | None = setting(None, "Agent whose example trajectory is drawn (null = the first embedding "
                                        "by name).", nullable=True)
    main_protocol: str = setting("seed", "Protocol of the Table-1 layout printed first (the paper's is seed).",
                                 choices=PROTOCOLS)
    headline_protocol: str = setting("objectnav", "The headline table: prior_gain per embedding in this protocol "
                                     "and stratum.", choices=PROTOCOLS)
    headline_stratum: str = setting("hard", "", choices=("all", *PLAYABLE_STRATA))
    kg_queries: tuple[str, ...] = setting(
        ("CreditCard", "Toilet", "Knife"), "\"What the models learned\": these query types' KG neighbourhoods "
        "beside each\nmodel's 5 most similar types.", unique=True)
