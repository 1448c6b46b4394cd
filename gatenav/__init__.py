"""gatenav: map-free gate-to-gate navigation for nano-drones.

Packages: ``hal`` (what the flight software sees), ``sitl`` (the PyBullet
simulated vehicle), ``perception``, ``control`` and ``mission``. Only ``hal``
backends and ``sitl`` know which vehicle is underneath.
"""

__version__ = "0.1.0"
