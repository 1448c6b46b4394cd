"""The simulated vehicle's wire protocols: what a ground station or a hardware backend talks to.

``crtp_server`` answers CRTP over UDP as a Crazyflie would (cflib's ``udp://`` driver);
``mavlink`` (a package) speaks MAVLink 2 as a PX4-like vehicle; ``cpx_wifi`` serves the AI-deck's
CPX over TCP as its ESP32 does. Each is a ``server.LinkServer``, polled every physics
tick (the "links" device on the simulation's schedule) and sees the vehicle only through
``vehicle.SimulatedVehicle``, the narrow view the session hands it.
"""
