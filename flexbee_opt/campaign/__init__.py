"""Campaigns: thousands of seeded flights on Dask, stored as Parquet, resumable, reported with confidence intervals.

- :mod:`.spec`: the campaign spec (TOML) as a typed :class:`CampaignSpec`; a flight's :class:`FlightKey`.
- :mod:`.overrides`: what a sweep or a parameter distribution may vary (by name, with units).
- :mod:`.flight`: one flight on a worker, rebuilt from its key (:func:`fly`).
- :mod:`.runner`: the Dask side: local cluster or a scheduler address, ``as_completed``, resume.
- :mod:`.store`: the results folder (flat Parquet part files, atomic writes).
- :mod:`.report`: per-cell statistics, paired comparisons, figures, markdown.
- :mod:`.replay`: one stored flight flown again, its log.csv and metrics.json written.

The command line is ``flexbee campaign run|report|replay`` (docs/campaigns.md).
"""

from .runner import CampaignSummary, RunOptions, run_campaign
from .spec import CampaignSpec, FlightKey, SpecError, load_spec, parse_spec

__all__ = ["CampaignSpec", "CampaignSummary", "FlightKey", "RunOptions", "SpecError", "load_spec", "parse_spec",
           "run_campaign"]
