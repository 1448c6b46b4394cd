"""The simulated STM32 firmware: commander + watchdog, PID cascade, mixer.

Shaped after the Crazyflie firmware (``commander.c``/``supervisor.c``,
``controller_pid.c``, ``position_controller_pid.c``,
``attitude_pid_controller.c``, ``power_distribution_quadrotor.c``) with the
gains and limits of ``platform_defaults_cf2.h``, so that setpoints tuned here
carry over to a real Crazyflie.
"""
