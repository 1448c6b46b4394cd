"""Flying a mission from a workstation: build the backend, run the loop, write the run folder.

``run`` owns the control loop and the summary, ``flightlog`` the per-tick log and the figures a
user reads, ``outputs`` the trajectory plot and the onboard GIF. The missions themselves (one
folder up) never import this package.
"""

from .run import fly, run_mission, write_run, write_summary

__all__ = ["fly", "run_mission", "write_run", "write_summary"]
