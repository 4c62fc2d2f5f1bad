"""Campaigns at scale: executors, a resumable run store, sweeps and the disturbance envelope.

* :mod:`sim.campaign.executors`: ``serial``, ``processes`` and ``dask`` (a ``LocalCluster``
  or a running cluster), one interface, a bounded window of runs in flight.
* :mod:`sim.campaign.store`: one row per run, written as it completes; Parquet parts; resume;
  :func:`load_campaign` reads a folder as one :class:`pandas.DataFrame`.
* :mod:`sim.campaign.core`: seeded campaigns of random scenarios (:func:`run_campaign`).
* :mod:`sim.campaign.sweep`: grids of derived scenarios times seeds; the loss sweep.
* :mod:`sim.campaign.envelope`: the largest constant wind each configuration tolerates.
"""

from sim.campaign.core import (
    CAMPAIGN_COLUMNS,
    CSV_COLUMNS,
    CampaignConfig,
    CampaignResult,
    campaign_scenarios,
    campaign_summary,
    default_campaign_dir,
    draw_scenario,
    resume_config,
    run_campaign,
)
from sim.campaign.executors import (
    EXECUTORS,
    DaskExecutor,
    Executor,
    ProcessExecutor,
    SerialExecutor,
    make_executor,
)
from sim.campaign.runs import (
    ROW_COLUMNS,
    TIMING_COLUMNS,
    VIOLATION_TOLERANCE,
    RunItem,
    run_row,
    violation_steps,
)
from sim.campaign.store import RunStore, load_campaign
from sim.campaign.sweep import (
    SWEEP_COLUMNS,
    SweepParam,
    loss_sweep,
    parse_param,
    run_sweep,
    sweep_table,
)

__all__ = [
    "CAMPAIGN_COLUMNS", "CSV_COLUMNS", "EXECUTORS", "ROW_COLUMNS", "SWEEP_COLUMNS",
    "TIMING_COLUMNS", "VIOLATION_TOLERANCE", "CampaignConfig", "CampaignResult",
    "DaskExecutor", "Executor", "ProcessExecutor", "RunItem", "RunStore", "SerialExecutor",
    "SweepParam", "campaign_scenarios", "campaign_summary", "default_campaign_dir",
    "draw_scenario", "load_campaign", "loss_sweep", "make_executor", "parse_param",
    "resume_config", "run_campaign", "run_row", "run_sweep", "sweep_table", "violation_steps",
]
