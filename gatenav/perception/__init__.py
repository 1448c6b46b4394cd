"""Gate detection: datasets, models, training, evaluation and the runtime detector.

The runtime part must not import ``gatenav.sitl``.
"""
