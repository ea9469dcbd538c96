"""What :meth:`HardwareCartPendulum.reset` runs before a run: centre the cart, calm the pole.

Protocol 1.0 latches an end-stop fault the instant a switch closes and refuses to arm while one
is pressed, so homing *onto* a switch would leave the cart stranded on it. The cart is therefore
centred with a position loop on the cart encoder, whose zero the calibration fixes (the
reference rig is powered up with the cart at the rail centre, ``docs/hardware.md``). While the
pendulum hangs, the same loop damps its swing: with the cart acceleration ``a`` the pole energy
about the hanging rest changes as ``dE/dt = -m L theta' a`` (``theta`` counter-clockwise
positive, ``L`` the centre-of-mass distance), so a force term ``+c theta'`` removes energy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["HomingController", "RestDetector"]


@dataclass(frozen=True)
class HomingController:
    """``F = -k_p (x - x_target) - k_d x' + c theta'`` [N] (``c`` only while hanging).

    kp_n_m : position gain [N/m]; with 1.1 kg moving, 40 N/m gives 6 rad/s and leaves a
        friction offset of ``F_c / k_p`` (2.5 mm for 0.1 N).
    kd_ns_m : velocity gain [N s/m] (critical damping: ``2 sqrt(k_p M)``).
    swing_damping_ns_rad : ``c`` [N s/rad].
    """

    kp_n_m: float = 40.0
    kd_ns_m: float = 14.0
    swing_damping_ns_rad: float = 1.5

    def force(self, x_m: float, x_dot_m_s: float, theta_dot_rad_s: float,
              damp_swing: bool, x_target_m: float = 0.0) -> float:
        """The homing force [N] (clamped afterwards by the homing guard)."""
        f = -self.kp_n_m * (x_m - x_target_m) - self.kd_ns_m * x_dot_m_s
        if damp_swing:
            f += self.swing_damping_ns_rad * theta_dot_rad_s
        return f


class RestDetector:
    """True once the pole and cart counts have stayed within a band for ``hold_ticks`` ticks.

    Counts, not estimated velocities: a single count step gives the filtered velocity a spike
    (``step / dt`` before the low-pass), while a resting encoder does not change at all.

    Parameters
    ----------
    pole_band_counts, cart_band_counts : int
        Largest distance from the band's anchor that still counts as resting [counts].
    hold_ticks : int
        Ticks the band must hold.
    """

    def __init__(self, pole_band_counts: int, cart_band_counts: int, hold_ticks: int):
        self.pole_band = max(0, int(pole_band_counts))
        self.cart_band = max(0, int(cart_band_counts))
        self.hold_ticks = max(1, int(hold_ticks))
        self._anchor: tuple[int, int] | None = None
        self._ticks = 0

    def update(self, pole_counts: int, cart_counts: int, ticks: int = 1) -> bool:
        """Feed one sample, ``ticks`` control periods after the previous one; at rest?"""
        a = self._anchor
        if a is None or abs(pole_counts - a[0]) > self.pole_band or \
                abs(cart_counts - a[1]) > self.cart_band:
            self._anchor = (pole_counts, cart_counts)
            self._ticks = 0
            return False
        self._ticks += ticks
        return self._ticks >= self.hold_ticks


def wrap_to(theta: float, centre: float) -> float:
    """``theta`` shifted by whole turns into ``(centre - pi, centre + pi]`` [rad]."""
    return theta - 2.0 * math.pi * math.floor((theta - centre + math.pi) / (2.0 * math.pi))
