"""Missions, written against the HAL only: identical on every backend.

``base`` is the contract the runner drives (``Mission``: step, abort and named hooks), ``registry``
maps ``mission.kind`` to the factory that builds a mission for a HAL, ``phases`` the take-off and
landing every mission shares; ``scripted`` (take-off / velocity pattern / land) and ``gate_mission``
(the paper's gate-to-gate state machine) are the shipped kinds. ``runner`` (a tool) owns the
control loop, the flight log, the summary and the run folder.
"""
