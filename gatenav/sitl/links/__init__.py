"""The simulated vehicle's wire protocols: what a ground station or a hardware backend talks to.

``crtp_server`` answers CRTP over UDP as a Crazyflie would (cflib's ``udp://`` driver);
``mavlink_endpoint`` speaks MAVLink 2 as a PX4-like vehicle. Each is a device on the
simulation's schedule (polled every physics tick) and sees the vehicle only through the
narrow view the simulation hands it.
"""
