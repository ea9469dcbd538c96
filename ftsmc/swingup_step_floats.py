"""Generated from ``ftsmc/swingup_step.py`` by ``scripts/write_float_steps.py``: the
float copy of its functions, the namespace calls inlined (:mod:`ftsmc.scalar_form`). Do not edit;
regenerate (tests/test_law_once.py checks it is current)."""
# ruff: noqa

import math

from .swingup_step import BALANCE, SWING_UP


def pole_energy(xp, k, th, theta_dot):
    """Pole energy relative to upright rest [J], ``1/2 J theta'^2 + m g L (cos(theta) - 1)``."""
    return 0.5 * k.J * theta_dot * theta_dot + k.m * k.g * k.L * (math.cos(th) - 1.0)


def stopping_point(xp, k, x, x_dot):
    """Where the balance's outer loop can stop the cart [m]: it runs on for ``lean_lag_s``
    while the lean builds up, then brakes at ``g tan(center_max_rad)``."""
    return x + x_dot * k.lean_lag_s + x_dot * abs(x_dot) * k.stop_gain


def catch_velocity_change(xp, k, th, theta_dot):
    """Cart velocity change [m/s] that bringing the pole from ``(theta, theta')`` to upright
    rest costs, when the reference glides there critically damped at ``w``
    (``reference_filter_rad_s``): integrating ``theta'' = 3/(4L) (g theta + x'')`` over the
    catch, ``dx' = -4L/3 theta' - g int theta dt`` with ``int theta dt = 2 theta / w +
    theta' / w^2`` along the glide."""
    return -4.0 / 3.0 * k.L * theta_dot - k.g * (2.0 * th / k.reference_filter_rad_s + theta_dot / (k.reference_filter_rad_s * k.reference_filter_rad_s))


def in_catch_region(xp, k, th, theta_dot, x, x_dot):
    """Whether the balance takes over at this state (``th`` wrapped): angle, rate, the
    unstable mode ``theta + theta'/lambda`` and the balance's stopping point after the catch
    within their bounds."""
    return (abs(th) < k.catch_angle_rad) & (abs(theta_dot) < k.catch_rate_rad_s) & (abs(th + theta_dot / k.upright_rate_s) < k.catch_capture_rad) & (abs(stopping_point(xp, k, x, x_dot + (-4.0 / 3.0 * k.L * theta_dot - k.g * (2.0 * th / k.reference_filter_rad_s + theta_dot / (k.reference_filter_rad_s * k.reference_filter_rad_s))))) < k.catch_cart_m)


def force_for_acceleration(xp, k, cos_th, sin_th, theta_dot, accel):
    """Cart force [N] that gives cart acceleration ``accel`` [m/s^2] on the nominal model: the
    cart equation with ``theta'' = 3/(4L) (g sin(theta) + cos(theta) x'')``."""
    return k.M * accel - k.m * k.L * (cos_th * (0.75 / k.L * (k.g * sin_th + cos_th * accel)) - theta_dot ** 2.0 * sin_th)


def supervisor_step(xp, k, state: tuple, law, t, theta, theta_dot, x, x_dot, r, r_dot, r_ddot) -> tuple:
    """One period from ``state`` = ``(mode, switches, pos, vel, xr, vr, x_int, forces,
    margin, armed, prev_th, prev_rate)`` (the smoothed lean and its rate, the cart trajectory
    of the reference, the centering integral, the last forces oldest first (a tuple), the
    adapted energy target, and the swing's adaptation memory); ``k`` holds the supervisor's
    numbers (:class:`ftsmc.swingup.SupervisorConstants`). Returns ``(u, saturated, state,
    (energy, ref, ref_dot), law_internals)``; the law's internals mean something only where
    the instance balances."""
    mode, switches, pos, vel, xr, vr, x_int, forces, margin, armed, prev_th, prev_rate = state
    th = math.pi - (math.pi - theta) % (2.0 * math.pi)
    energy = 0.5 * k.J * theta_dot * theta_dot + k.m * k.g * k.L * (math.cos(th) - 1.0)
    abs_th = abs(th)
    catch = (mode == SWING_UP) & (abs_th < k.catch_angle_rad)
    if catch:
        catch = catch & ((abs(th) < k.catch_angle_rad) & (abs(theta_dot) < k.catch_rate_rad_s) & (abs(th + theta_dot / k.upright_rate_s) < k.catch_capture_rad) & (abs(stopping_point(xp, k, x, x_dot + (-4.0 / 3.0 * k.L * theta_dot - k.g * (2.0 * th / k.reference_filter_rad_s + theta_dot / (k.reference_filter_rad_s * k.reference_filter_rad_s))))) < k.catch_cart_m))
    release = (mode == BALANCE) & (abs_th > k.release_angle_rad)
    if catch:
        law.reset_where(catch)
        pos = th - r if catch else pos
        vel = theta_dot - r_dot if catch else vel
        xr = 0.0 if catch else xr
        vr = 0.0 if catch else vr
        x_int = 0.0 if catch else x_int
    switches = switches + (catch | release)
    mode = BALANCE if catch else SWING_UP if release else mode
    balance = mode == BALANCE
    if balance:
        u, ref, ref_dot, law_internals, pos, vel, xr, vr, x_int = _balance(xp, k, law, t, th, theta_dot, x, x_dot, r, r_dot, r_ddot, balance, pos, vel, xr, vr, x_int, forces)
    else:
        u = ref = ref_dot = math.nan
        law_internals = None
    if not balance:
        swing = not balance
        margin, armed, prev_th, prev_rate = _adapt_energy_target(xp, k, th, theta_dot, swing, margin, armed, prev_th, prev_rate)
        u = u if balance else _swing(xp, k, th, theta_dot, x, x_dot, energy, margin)
        ref = ref if balance else math.nan
        ref_dot = ref_dot if balance else math.nan
    high = u > k.u_limit
    low = u < k.minus_u_limit
    saturated = high | low
    u = k.u_limit if high else k.minus_u_limit if low else u
    if k.horizon:
        forces = (*forces[1:], u)
    return (u, saturated, (mode, switches, pos, vel, xr, vr, x_int, forces, margin, armed, prev_th, prev_rate), (energy, ref, ref_dot), law_internals)


def _balance(xp, k, law, t, th, theta_dot, x, x_dot, r, r_dot, r_ddot, balance, pos, vel, xr, vr, x_int, forces):
    """The inner law on the pole reference plus the cart-centering lean, for the instances in
    ``balance``: the command, the reference, the law's internals and the next lean filter,
    cart trajectory and integral."""
    dt = k.dt
    feedforward = k.feedforward & balance
    if feedforward:
        w = k.cart_feedforward_rad_s
        a_d = (4.0 / 3.0 * k.L * r_ddot - k.g * math.sin(r)) / math.cos(r)
        cx = x - xr if feedforward else x
        cv = x_dot - vr if feedforward else x_dot
        xr, vr = (xr + dt * vr if feedforward else xr, vr + dt * (a_d - 2.0 * w * vr - w * w * xr) if feedforward else vr)
    else:
        cx, cv = (x, x_dot)
    cmax = k.center_max_rad
    raw = k.center_kx_rad_m * cx + k.center_kv_rad_s_m * cv + k.center_ki_rad_s_m * x_int
    lean = raw / cmax
    lean = cmax * (-1.0 if lean < -1.0 else 1.0 if lean > 1.0 else lean)
    brake = (k.center_rail_m > 0.0) & (x * x_dot > 0.0)
    if brake:
        brake = brake & (abs(x + x_dot * k.lean_lag_s + x_dot * abs(x_dot) * k.stop_gain) > k.rail_limit_m - k.center_rail_m)
        lean = cmax * (1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0) if brake else lean
    grow = balance & k.integral & (abs(raw) < cmax)
    if grow:
        v = x_int + dt * cx
        v = v if v < k.int_bound else k.int_bound
        v = v if v > k.minus_int_bound else k.minus_int_bound
        x_int = v if grow else x_int
    wn = k.reference_filter_rad_s
    acc = wn * wn * (lean - pos) - 2.0 * wn * vel
    ref, ref_dot, ref_ddot = (r + pos, r_dot + vel, r_ddot + acc)
    pos, vel = (pos + dt * vel if balance else pos, vel + dt * acc if balance else vel)
    th_p, rate_p = (th, theta_dot)
    a1, b0 = (k.a1, k.b0)
    if k.uniform_steps:
        for force in forces:
            th_p, rate_p = (th_p + dt * rate_p, rate_p + dt * (a1 * th_p + b0 * force))
    else:
        horizon = k.horizon
        for i in range(horizon):
            on = k.steps >= horizon - i
            th_p, rate_p = (th_p + dt * rate_p if on else th_p, rate_p + dt * (a1 * th_p + b0 * forces[i]) if on else rate_p)
    u, law_internals = law.step_where(balance, t, th_p, rate_p, ref, ref_dot, ref_ddot)
    return (u, ref, ref_dot, law_internals, pos, vel, xr, vr, x_int)


def _swing(xp, k, th, theta_dot, x, x_dot, energy, margin):
    """Energy pumping toward ``E0``, cart centering and the rail brake, as a force [N]."""
    amax = k.max_swing_accel_m_s2
    cos_th = math.cos(th)
    direction = -1.0 if theta_dot * cos_th < 0.0 else 1.0
    deficit = (margin * k.mgl - energy) / k.mgl
    accel = k.energy_gain * deficit * direction / amax
    accel = amax * (-1.0 if accel < -1.0 else 1.0 if accel > 1.0 else accel)
    accel = accel - (k.swing_center_kx * x + k.swing_center_kv * x_dot)
    brake = (k.rail_limit_m - abs(x) < k.rail_brake_m) & (x * x_dot > 0)
    accel = -(1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0) * amax * 1.5 if brake else accel
    accel = accel if accel < 2.0 * amax else 2.0 * amax
    accel = accel if accel > -2.0 * amax else -2.0 * amax
    friction = k.cart_friction_n * math.tanh(x_dot / k.friction_velocity_m_s) + k.cart_damping_ns_m * x_dot
    sin_th = math.sin(th)
    return k.M * accel - k.m * k.L * (cos_th * (0.75 / k.L * (k.g * sin_th + cos_th * accel)) - theta_dot ** 2.0 * sin_th) + friction


def _adapt_energy_target(xp, k, th, theta_dot, swing, margin, armed, prev_th, prev_rate):
    """Once per swing, for the instances in ``swing``, move the energy target toward the one
    that reaches the catch region (:meth:`ftsmc.swingup.SwingUpSupervisor` docstring): over
    the top without a catch means too much energy, a turning point in the upper half too
    little; the pole must pass the lower half between two adaptations. An encoder's angle can
    read exactly 0 at the top, so a crossing is a step from below zero to zero or above, or
    from zero or above to below zero."""
    low = abs(th) > 0.5 * math.pi
    step = k.energy_margin_step
    candidate = swing & (not low) & armed & (step != 0.0)
    over = candidate & ((prev_th < 0.0) & (th >= 0.0) | (th < 0.0) & (prev_th >= 0.0))
    short = candidate & (not over) & (prev_rate * theta_dot < 0.0)
    changed = over | short
    if changed:
        moved = min(k.energy_margin_max, max(k.minus_energy_margin_max, margin + (-step if over else step)))
        margin = moved if changed else margin
    armed = True if swing & low else False if changed else armed
    return (margin, armed, th if swing else prev_th, theta_dot if swing else prev_rate)
