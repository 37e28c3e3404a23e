"""When the scene is at rest, and objects at rest put to sleep.

A resting object costs most of a physics step: with eight blocks on the table and the arm away, a step took
0.47 ms, and 0.055 ms once they slept (the arm and the table alone: 0.038 ms). Bullet skips the collision
tests and the solver of a sleeping body until an awake one touches it (the arm, or an object the arm moves),
which wakes it and every body resting on it (one simulation island).

PyBullet's bodies never sleep unless allowed to (`allow_sleep`), and then by Bullet's own rule: slower than a
threshold for 2 s of simulated time. Bullet's default threshold (|v|^2 + |w|^2 < 0.05 in SI units, about
0.2 m/s) would stop an object still sliding at 0.1 m/s; `SLEEP_THRESHOLD` is `at_rest`'s own speed squared, so
nothing sleeps that `at_rest` calls moving. That rule alone saved nothing in the cell: the arm touches the pile
every primitive, and a pile is one island, so it was rarely still for 2 s (results/physics-steps/). So a scene
that settling finds at rest is put to sleep at once (`put_to_sleep`); a body that then moves faster than the
threshold in the next step wakes by the same rule.

Between settles a scene is only partly at rest: the arm's touch wakes the objects its links' bounding boxes
overlap and every object whose box overlaps theirs (one island), and they stay awake until the next settle
ends, while the hand lifts one object away or a cylinder rolls on alone. `RestWatch` puts each object to sleep
that has been at rest at two checks in a row and touches something (Bullet itself wakes a body that gravity
speeds up again, as at the top of a throw: the two guards are for what Bullet might keep asleep); Bullet keeps it
awake as long as an awake body's box overlaps its island, and lets it sleep as soon as none does. Bullet also
wakes a body turning faster than 0.01 rad/s (its threshold adds |w|^2 to |v|^2), so that is where a turning
object really sleeps.
"""

from __future__ import annotations

import pybullet as p

REST_SPEED = 0.01  # m/s: an object slower than this, and spinning slower than REST_SPIN, is at rest
REST_SPIN = 10 * REST_SPEED  # rad/s
# Bullet's deactivation compares |v|^2 + |w|^2 (SI units) with this: below both limits of `at_rest` together
SLEEP_THRESHOLD = REST_SPEED * REST_SPEED


def at_rest(client: int, bodies, speed: float = REST_SPEED, spin: float = REST_SPIN) -> bool:
    """Whether every body moves slower than `speed` and spins slower than `spin`."""
    return all(_slow(p.getBaseVelocity(body, physicsClientId=client), speed, spin) for body in bodies)


def _slow(velocity, speed: float = REST_SPEED, spin: float = REST_SPIN) -> bool:
    """`velocity` (linear, angular) within `speed` and `spin` (sums of squares: a tenth of np.linalg.norm's time,
    which checks every few steps of every object felt)."""
    (vx, vy, vz), (wx, wy, wz) = velocity
    return vx * vx + vy * vy + vz * vz <= speed * speed and wx * wx + wy * wy + wz * wz <= spin * spin


def put_to_sleep(client: int, bodies) -> None:
    """Sleep now: the caller has seen the bodies at rest (`at_rest`)."""
    for body in bodies:
        p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_SLEEP, physicsClientId=client)


class RestWatch:
    """Objects at rest at two checks in a row that touch something are put to sleep (see the module's text)."""

    def __init__(self) -> None:
        self._resting: set[int] = set()  # bodies at rest at the last check
        self._asleep: dict[int, tuple] = {}  # body -> its velocity when put to sleep

    def check(self, client: int, bodies) -> None:
        resting, still_asleep, velocity_of = set(), {}, {}
        for body in bodies:
            velocity = velocity_of[body] = p.getBaseVelocity(body, physicsClientId=client)
            if self._asleep.get(body) == velocity:  # not integrated since: still asleep, nothing to do
                resting.add(body)
                still_asleep[body] = velocity
            elif _slow(velocity):
                resting.add(body)
        asleep = [body for body in (resting & self._resting) - still_asleep.keys()
                  if p.getContactPoints(bodyA=body, physicsClientId=client)]
        put_to_sleep(client, asleep)
        self._asleep = still_asleep | {body: velocity_of[body] for body in asleep}
        self._resting = resting

    def forget(self) -> None:
        self._resting.clear()
        self._asleep.clear()


def allow_sleep(client: int, body: int) -> None:
    """Let Bullet put `body` to sleep once it has been slower than SLEEP_THRESHOLD for 2 s of simulated time."""
    p.changeDynamics(body, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, sleepThreshold=SLEEP_THRESHOLD,
                     physicsClientId=client)
