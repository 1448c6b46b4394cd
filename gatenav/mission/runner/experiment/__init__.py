"""The machinery of ``gatenav experiment`` that knows nothing of configs (``gatenav/experiment.py``
reads the experiment file, builds the configs and holds the flight function): ``execute`` flies
tasks in this process, a spawned process pool or Ray tasks and keeps results.jsonl, ``report``
makes the tables (bootstrap intervals) and the per-cell trajectory overlays from it.
"""

from .execute import EXECUTORS, Progress, read_results, run_flights
from .report import bootstrap_ci, plot_cells, slug, tabulate, write_tables

__all__ = ["EXECUTORS", "Progress", "bootstrap_ci", "plot_cells", "read_results", "run_flights", "slug", "tabulate",
           "write_tables"]
