"""Software in the loop: a simulated Crazyflie 2.1 with AI-deck and Flow-deck.

``world`` builds rooms and gates in PyBullet, ``vehicle`` is the rigid body
and its motors, ``sensors`` the IMU/ToF/flow models, ``camera`` the Himax
camera, ``estimator`` and ``firmware`` what the STM32 runs, ``simulator`` the
lockstep loop, and ``backend`` exposes it all through the HAL.
"""
