"""The vehicles behind the HAL, side by side: the PyBullet SITL, a Crazyflie (cflib), a MAVLink vehicle.

``registry`` picks one by the config's ``backend`` name (lazily: choosing the SITL does not import
cflib, choosing a Crazyflie does not import PyBullet); ``assembly`` holds what the hardware
backends share (the wall clock, the thread-safe event bridge, link staleness, the HAL assembly);
``sitl``, ``crazyflie`` and ``mavlink`` are the three backends. The missions above never import
this package: they get a ``Hal``.
"""
