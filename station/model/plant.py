r"""The virtual dynamic model ("plant"): a point of mass M with viscous damping B.

.. math::  M \dot v = \sum F - B v, \qquad \dot x = v

integrated with semi-implicit (symplectic) Euler at a fixed step: ``v += dt (F - B v) / M``
then ``x += dt v``. For the protocol defaults (M = 2 kg, B = 8 N s/m) and impedances up to
K = 1000 N/m, B_total = 100 N s/m the step is stable at dt = 1 ms: the discrete update is
stable while ``dt^2 K / M + dt B / M < 2`` (here 0.0005 + 0.05).
"""

from __future__ import annotations

from dataclasses import dataclass

#: A velocity smaller than this [m/s] is exactly 0: a point coasting to rest under damping
#: alone reaches 0 instead of decaying into subnormal numbers (which get stuck at 5e-324, and
#: which a device echoing the state back, e.g. a damping term ``-b v``, would send and have
#: its packets rejected as malformed, docs/udp.md). 1e-15 m/s: a dead zone of 2e-12 N.
REST_SPEED_M_PER_S = 1e-15


@dataclass
class PointMass:
    """State and parameters of the controlled point (SI units)."""

    mass_kg: float
    damping_n_s_per_m: float
    x: float = 0.0
    y: float = 0.0
    vx: float = 0.0
    vy: float = 0.0

    def __post_init__(self) -> None:
        if not self.mass_kg > 0:
            raise ValueError(f"mass_kg must be > 0 (got {self.mass_kg})")
        if self.damping_n_s_per_m < 0:
            raise ValueError(f"damping_n_s_per_m must be >= 0 (got {self.damping_n_s_per_m})")

    def step(self, fx: float, fy: float, dt: float) -> None:
        """Advance by dt under the total external force (fx, fy) [N]."""
        inv_m = 1.0 / self.mass_kg
        b = self.damping_n_s_per_m
        self.vx += dt * (fx - b * self.vx) * inv_m
        self.vy += dt * (fy - b * self.vy) * inv_m
        if abs(self.vx) < REST_SPEED_M_PER_S:
            self.vx = 0.0
        if abs(self.vy) < REST_SPEED_M_PER_S:
            self.vy = 0.0
        self.x += dt * self.vx
        self.y += dt * self.vy

    def place(self, x: float, y: float) -> None:
        """Put the point at rest at (x, y)."""
        self.x, self.y, self.vx, self.vy = x, y, 0.0, 0.0


def stable_step(mass_kg: float, damping_n_s_per_m: float, stiffness_n_per_m: float,
                dt: float) -> bool:
    """Stability of semi-implicit Euler for ``M a = -K x - B v`` at step dt."""
    return dt * dt * stiffness_n_per_m / mass_kg + dt * damping_n_s_per_m / mass_kg < 2.0
