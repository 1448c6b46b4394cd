"""Control laws the mission uses (IBVS lands here with the gate mission).

Must not import ``gatenav.sitl``: it runs unchanged on every backend.
"""
