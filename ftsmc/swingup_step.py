"""One period of the swing-up supervisor (:mod:`ftsmc.swingup`, the paper's experiment), written
once for one supervisor and for ``N``: :func:`supervisor_step` runs on Python floats (``xp`` =
:data:`ftsmc.law_ops.SCALAR`; :class:`ftsmc.swingup.SwingUpSupervisor` runs its copy compiled
for floats by :mod:`ftsmc.scalar_form`) and on numpy arrays of shape ``(N,)``
(:class:`ftsmc.array_ops.ArrayOps`; :class:`ftsmc.batch_swingup.BatchSwingUp`), with the same
floats either way. Each instance switches on its own; the inner law is stepped through
``law.step_where(balance, ...)`` for the instances in balance only and reset through
``law.reset_where(catch)`` at a catch, so its integral and adaptive gains evolve as in a
single supervisor. What the terms mean: the module docstring of :mod:`ftsmc.swingup`.

Controller core: numpy and math only.
"""

from __future__ import annotations

import math

__all__ = ["BALANCE", "SWING_UP", "catch_velocity_change", "force_for_acceleration",
           "in_catch_region", "pole_energy", "stopping_point", "supervisor_step"]

SWING_UP, BALANCE = 0, 1


def pole_energy(xp, k, th, theta_dot):
    """Pole energy relative to upright rest [J], ``1/2 J theta'^2 + m g L (cos(theta) - 1)``."""
    return 0.5 * k.J * theta_dot * theta_dot + k.m * k.g * k.L * (xp.cos(th) - 1.0)


def stopping_point(xp, k, x, x_dot):
    """Where the balance's outer loop can stop the cart [m]: it runs on for ``lean_lag_s``
    while the lean builds up, then brakes at ``g tan(center_max_rad)``."""
    return x + x_dot * k.lean_lag_s + x_dot * xp.abs(x_dot) * k.stop_gain


def catch_velocity_change(xp, k, th, theta_dot):
    """Cart velocity change [m/s] that bringing the pole from ``(theta, theta')`` to upright
    rest costs, when the reference glides there critically damped at ``w``
    (``reference_filter_rad_s``): integrating ``theta'' = 3/(4L) (g theta + x'')`` over the
    catch, ``dx' = -4L/3 theta' - g int theta dt`` with ``int theta dt = 2 theta / w +
    theta' / w^2`` along the glide."""
    return (-4.0 / 3.0 * k.L * theta_dot
            - k.g * (2.0 * th / k.reference_filter_rad_s
                     + theta_dot / (k.reference_filter_rad_s * k.reference_filter_rad_s)))


def in_catch_region(xp, k, th, theta_dot, x, x_dot):
    """Whether the balance takes over at this state (``th`` wrapped): angle, rate, the
    unstable mode ``theta + theta'/lambda`` and the balance's stopping point after the catch
    within their bounds."""
    return ((xp.abs(th) < k.catch_angle_rad) & (xp.abs(theta_dot) < k.catch_rate_rad_s)
            & (xp.abs(th + theta_dot / k.upright_rate_s) < k.catch_capture_rad)
            & (xp.abs(stopping_point(xp, k, x, x_dot + catch_velocity_change(xp, k, th,
                                                                              theta_dot)))
               < k.catch_cart_m))


def force_for_acceleration(xp, k, cos_th, sin_th, theta_dot, accel):
    """Cart force [N] that gives cart acceleration ``accel`` [m/s^2] on the nominal model: the
    cart equation with ``theta'' = 3/(4L) (g sin(theta) + cos(theta) x'')``."""
    return k.M * accel - k.m * k.L * (cos_th * (0.75 / k.L * (k.g * sin_th + cos_th * accel))
                                      - xp.power(theta_dot, 2.0) * sin_th)


def supervisor_step(xp, k, state: tuple, law, t, theta, theta_dot, x, x_dot, r, r_dot, r_ddot
                    ) -> tuple:
    """One period from ``state`` = ``(mode, switches, pos, vel, xr, vr, x_int, forces,
    margin, armed, prev_th, prev_rate)`` (the smoothed lean and its rate, the cart trajectory
    of the reference, the centering integral, the last forces oldest first (a tuple), the
    adapted energy target, and the swing's adaptation memory); ``k`` holds the supervisor's
    numbers (:class:`ftsmc.swingup.SupervisorConstants`). Returns ``(u, saturated, state,
    (energy, ref, ref_dot), law_internals)``; the law's internals mean something only where
    the instance balances."""
    mode, switches, pos, vel, xr, vr, x_int, forces, margin, armed, prev_th, prev_rate = state
    th = math.pi - xp.mod(math.pi - theta, 2.0 * math.pi)  # wrapped to (-pi, pi]
    energy = pole_energy(xp, k, th, theta_dot)
    abs_th = xp.abs(th)
    catch = (mode == SWING_UP) & (abs_th < k.catch_angle_rad)
    if xp.count(catch):  # the rest of the catch region, and the balance's stopping point
        catch = catch & in_catch_region(xp, k, th, theta_dot, x, x_dot)
    release = (mode == BALANCE) & (abs_th > k.release_angle_rad)
    if xp.count(catch):
        law.reset_where(catch)
        # Bumpless transfer: the smoothed reference starts at the caught state and glides to
        # upright, so the law starts with no error and no reaching kick on the cart.
        pos = xp.where(catch, th - r, pos)
        vel = xp.where(catch, theta_dot - r_dot, vel)
        xr = xp.where(catch, 0.0, xr)
        vr = xp.where(catch, 0.0, vr)
        x_int = xp.where(catch, 0.0, x_int)
    switches = switches + (catch | release)
    mode = xp.where(catch, BALANCE, xp.where(release, SWING_UP, mode))
    balance = mode == BALANCE
    if xp.count(balance):
        u, ref, ref_dot, law_internals, pos, vel, xr, vr, x_int = _balance(
            xp, k, law, t, th, theta_dot, x, x_dot, r, r_dot, r_ddot, balance, pos, vel, xr,
            vr, x_int, forces)
    else:
        u = ref = ref_dot = math.nan
        law_internals = None
    if not xp.all(balance):
        swing = xp.logical_not(balance)
        margin, armed, prev_th, prev_rate = _adapt_energy_target(
            xp, k, th, theta_dot, swing, margin, armed, prev_th, prev_rate)
        u = xp.where(balance, u, _swing(xp, k, th, theta_dot, x, x_dot, energy, margin))
        ref = xp.where(balance, ref, math.nan)
        ref_dot = xp.where(balance, ref_dot, math.nan)
    high = u > k.u_limit
    low = u < k.minus_u_limit
    saturated = high | low
    u = xp.where(high, k.u_limit, xp.where(low, k.minus_u_limit, u))
    if k.horizon:
        forces = (*forces[1:], u)
    return (u, saturated, (mode, switches, pos, vel, xr, vr, x_int, forces, margin, armed,
                           prev_th, prev_rate), (energy, ref, ref_dot), law_internals)


def _balance(xp, k, law, t, th, theta_dot, x, x_dot, r, r_dot, r_ddot, balance, pos, vel, xr,
             vr, x_int, forces):
    """The inner law on the pole reference plus the cart-centering lean, for the instances in
    ``balance``: the command, the reference, the law's internals and the next lean filter,
    cart trajectory and integral."""
    dt = k.dt
    feedforward = k.feedforward & balance
    if xp.count(feedforward):  # the cart trajectory a theta reference demands
        w = k.cart_feedforward_rad_s
        a_d = (4.0 / 3.0 * k.L * r_ddot - k.g * xp.sin(r)) / xp.cos(r)
        cx = xp.where(feedforward, x - xr, x)
        cv = xp.where(feedforward, x_dot - vr, x_dot)
        xr, vr = (xp.where(feedforward, xr + dt * vr, xr),
                  xp.where(feedforward, vr + dt * (a_d - 2.0 * w * vr - w * w * xr), vr))
    else:
        cx, cv = x, x_dot
    # Outer loop: lean toward the side the cart must go, through a 2nd-order filter; the
    # integral is frozen while the lean saturates and bounded so it alone cannot saturate.
    cmax = k.center_max_rad
    raw = k.center_kx_rad_m * cx + k.center_kv_rad_s_m * cv + k.center_ki_rad_s_m * x_int
    lean = raw / cmax
    lean = cmax * xp.clip(lean, -1.0, 1.0)
    brake = (k.center_rail_m > 0.0) & (x * x_dot > 0.0)
    if xp.count(brake):  # brake with the largest lean where the rail is near
        brake = brake & (xp.abs(stopping_point(xp, k, x, x_dot))
                         > k.rail_limit_m - k.center_rail_m)
        lean = xp.where(brake, cmax * xp.sign(x), lean)
    grow = balance & k.integral & (xp.abs(raw) < cmax)
    if xp.count(grow):
        v = x_int + dt * cx
        v = xp.where(v < k.int_bound, v, k.int_bound)  # min(bound, v)
        v = xp.where(v > k.minus_int_bound, v, k.minus_int_bound)  # max(-bound, v)
        x_int = xp.where(grow, v, x_int)
    wn = k.reference_filter_rad_s
    acc = wn * wn * (lean - pos) - 2.0 * wn * vel
    ref, ref_dot, ref_ddot = r + pos, r_dot + vel, r_ddot + acc
    pos, vel = xp.where(balance, pos + dt * vel, pos), xp.where(balance, vel + dt * acc, vel)
    # The pole state predicted over each instance's last prediction_steps forces, on the
    # upright linearisation (explicit Euler at dt).
    th_p, rate_p = th, theta_dot
    a1, b0 = k.a1, k.b0
    if k.uniform_steps:  # every instance predicts over the whole history (one supervisor)
        for force in forces:
            th_p, rate_p = th_p + dt * rate_p, rate_p + dt * (a1 * th_p + b0 * force)
    else:
        horizon = k.horizon
        for i in range(horizon):
            on = k.steps >= horizon - i
            th_p, rate_p = (xp.where(on, th_p + dt * rate_p, th_p),
                            xp.where(on, rate_p + dt * (a1 * th_p + b0 * forces[i]), rate_p))
    u, law_internals = law.step_where(balance, t, th_p, rate_p, ref, ref_dot, ref_ddot)
    return u, ref, ref_dot, law_internals, pos, vel, xr, vr, x_int


def _swing(xp, k, th, theta_dot, x, x_dot, energy, margin):
    """Energy pumping toward ``E0``, cart centering and the rail brake, as a force [N]."""
    amax = k.max_swing_accel_m_s2
    cos_th = xp.cos(th)
    direction = xp.where(theta_dot * cos_th < 0.0, -1.0, 1.0)  # sgn, at rest hanging: 1
    deficit = (margin * k.mgl - energy) / k.mgl
    accel = k.energy_gain * deficit * direction / amax
    accel = amax * xp.clip(accel, -1.0, 1.0)
    accel = accel - (k.swing_center_kx * x + k.swing_center_kv * x_dot)
    brake = (k.rail_limit_m - xp.abs(x) < k.rail_brake_m) & (x * x_dot > 0)
    accel = xp.where(brake, -xp.sign(x) * amax * 1.5, accel)  # heading for the rail limit
    accel = xp.where(accel < 2.0 * amax, accel, 2.0 * amax)  # min(2 a_max, accel)
    accel = xp.where(accel > -2.0 * amax, accel, -2.0 * amax)  # max(-2 a_max, ...)
    friction = k.cart_friction_n * xp.tanh(x_dot / k.friction_velocity_m_s) \
        + k.cart_damping_ns_m * x_dot
    sin_th = xp.sin(th)
    return force_for_acceleration(xp, k, cos_th, sin_th, theta_dot, accel) + friction


def _adapt_energy_target(xp, k, th, theta_dot, swing, margin, armed, prev_th, prev_rate):
    """Once per swing, for the instances in ``swing``, move the energy target toward the one
    that reaches the catch region (:meth:`ftsmc.swingup.SwingUpSupervisor` docstring): over
    the top without a catch means too much energy, a turning point in the upper half too
    little; the pole must pass the lower half between two adaptations. An encoder's angle can
    read exactly 0 at the top, so a crossing is a step from below zero to zero or above, or
    from zero or above to below zero."""
    low = xp.abs(th) > 0.5 * math.pi
    step = k.energy_margin_step
    candidate = swing & xp.logical_not(low) & armed & (step != 0.0)
    over = candidate & (((prev_th < 0.0) & (th >= 0.0)) | ((th < 0.0) & (prev_th >= 0.0)))
    short = candidate & xp.logical_not(over) & (prev_rate * theta_dot < 0.0)
    changed = over | short
    if xp.count(changed):
        moved = xp.minimum(k.energy_margin_max, xp.maximum(k.minus_energy_margin_max,
                                                           margin + xp.where(over, -step,
                                                                             step)))
        margin = xp.where(changed, moved, margin)
    armed = xp.where(swing & low, True, xp.where(changed, False, armed))
    return (margin, armed, xp.where(swing, th, prev_th),
            xp.where(swing, theta_dot, prev_rate))
