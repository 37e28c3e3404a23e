"""When the scene is at rest, and objects at rest put to sleep.

A resting object costs most of a physics step: with eight blocks on the table and the arm away, a step took
0.47 ms and 0.055 ms once they slept (the arm and the table alone: 0.038 ms). Bullet skips the collision
tests and the solver for a sleeping body until an awake one touches it (the arm, or an object the arm moves),
which wakes it and every body resting on it (Bullet's simulation islands). So objects are put to sleep once
the scene is at rest by the same test that ends settling; Bullet's own deactivation (a body that has moved
slower than `SLEEP_THRESHOLD` for 2 s of simulated time) is kept stricter than that test, so nothing sleeps that
`at_rest` would call moving.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

REST_SPEED = 0.01  # m/s: an object slower than this, and spinning slower than REST_SPIN, is at rest
REST_SPIN = 10 * REST_SPEED  # rad/s
# Bullet's deactivation compares |v|^2 + |w|^2 (SI units) with this: below both limits of `at_rest` together
SLEEP_THRESHOLD = REST_SPEED * REST_SPEED


def at_rest(client: int, bodies, speed: float = REST_SPEED, spin: float = REST_SPIN) -> bool:
    """Whether every body moves slower than `speed` and spins slower than `spin`."""
    for body in bodies:
        linear, angular = p.getBaseVelocity(body, physicsClientId=client)
        if np.linalg.norm(linear) > speed or np.linalg.norm(angular) > spin:
            return False
    return True


def allow_sleep(client: int, body: int) -> None:
    """Let Bullet put `body` to sleep (PyBullet's bodies never sleep unless told they may)."""
    p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, sleepThreshold=SLEEP_THRESHOLD,
                     physicsClientId=client)


def put_to_sleep(client: int, bodies) -> None:
    """Sleep now: the caller has seen the bodies at rest (`at_rest`)."""
    for body in bodies:
        p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=client)
