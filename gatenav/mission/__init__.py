"""Missions, written against the HAL only: identical on every backend.

``scripted`` is the take-off / velocity pattern / land flight; ``runner``
owns the control loop, logging and the summary; ``flightlog`` turns a log
into the figures a user reads.
"""
