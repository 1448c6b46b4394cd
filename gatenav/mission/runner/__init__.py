"""Flying a mission from a workstation: build the backend, run the loop, write the run folder.

``run`` owns the control loop and the summary, ``flightlog`` the per-tick log (streamed to disk as
it is flown) and the figures a user reads, ``outputs`` the output-path checks, the trajectory plot
and the onboard GIF, ``interrupt`` what SIGINT and SIGTERM do to a run. The missions themselves
(one folder up) never import this package.
"""

from .interrupt import Interrupted, exit_code
from .run import fly, run_mission, write_run, write_summary

__all__ = ["Interrupted", "exit_code", "fly", "run_mission", "write_run", "write_summary"]
