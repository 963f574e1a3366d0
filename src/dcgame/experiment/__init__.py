"""The experiment layer: one specification, TOML in and out, one runner, tables, statistics, presets.

- :mod:`~dcgame.experiment.spec`: frozen dataclasses experiment → parts → scenarios; fingerprints
  and manifests derived from their fields;
- :mod:`~dcgame.experiment.toml`: study files parsed into the specification, and written back;
- :mod:`~dcgame.experiment.runner`: the one runner (chunks, resume, processes, Dask);
- :mod:`~dcgame.experiment.tables`: engine output → tidy tables and summaries;
- :mod:`~dcgame.experiment.stats`: bootstrap intervals and paired tests;
- :mod:`~dcgame.experiment.presets`: the paper's study;
- :mod:`~dcgame.experiment.api`: :class:`Study` and :class:`StudyResult`, for notebooks.
"""

from .api import Study, StudyResult
from .runner import run_campaign, run_sweep
from .spec import PartConfig, Scenario, StudyConfig, Sweep
from .tables import SweepResult

__all__ = ["Study", "StudyResult", "StudyConfig", "PartConfig", "Scenario", "Sweep", "SweepResult",
           "run_campaign", "run_sweep"]  # fmt: skip
