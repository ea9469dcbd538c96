"""URDF of the cart-pendulum, from the same geometry as the MJCF model.

Published once on ``/robot_description`` so that Rerun (and Foxglove) draw the rig from the
MCAP log alone, posed by the ``/tf`` transforms ``world -> cart -> pole``. Link and joint names
follow ``models/cart_pendulum.xml``: the prismatic joint ``slider`` along +x, the continuous
joint ``hinge`` about -y, so that a positive angle turns the pole counter-clockwise in the front
view (tip toward -x), the sign convention of :mod:`ftsmc.envs.interface`. The rail and its end stops
are visuals of the ``world`` link, which needs no transform of its own.
"""

from __future__ import annotations

import functools
import math
import re

from ..errors import ConfigError
from . import CartPoleGeometry

__all__ = ["COLORS", "cart_pole_urdf", "geometry_from_mjcf", "pole_quaternion"]

#: RGBA of the visuals (also used by the live Rerun scene).
COLORS: dict[str, tuple[float, float, float, float]] = {
    "rail": (0.55, 0.57, 0.60, 1.0),
    "stop": (0.85, 0.20, 0.15, 1.0),
    "cart": (0.20, 0.45, 0.85, 1.0),
    "pole": (0.98, 0.60, 0.10, 1.0),
}

#: Rail cross-section (y, z) and end-stop thickness along x [m]: drawing only.
RAIL_SECTION_M = (0.03, 0.02)
STOP_THICKNESS_M = 0.02


def pole_quaternion(theta: float) -> tuple[float, float, float, float]:
    """Rotation (x, y, z, w) of the pole frame in the cart frame for angle ``theta`` [rad].

    A rotation by ``theta`` about -y: the pole axis +z goes to ``(-sin theta, 0, cos theta)``.
    """
    return (0.0, -math.sin(0.5 * theta), 0.0, math.cos(0.5 * theta))


def _fmt(*values: float) -> str:
    return " ".join(f"{v:.6g}" for v in values)


def _material(name: str) -> str:
    return f'<material name="{name}"><color rgba="{_fmt(*COLORS[name])}"/></material>'


def _box_visual(name: str, xyz, size, color: str) -> str:
    return (
        f'    <visual name="{name}"><origin xyz="{_fmt(*xyz)}" rpy="0 0 0"/>'
        f'<geometry><box size="{_fmt(*size)}"/></geometry>{_material(color)}</visual>\n'
    )


def _inertial(mass: float, xyz, ixx: float, iyy: float, izz: float) -> str:
    return (
        f'    <inertial><origin xyz="{_fmt(*xyz)}" rpy="0 0 0"/><mass value="{mass:.6g}"/>'
        f'<inertia ixx="{ixx:.6g}" ixy="0" ixz="0" iyy="{iyy:.6g}" iyz="0" izz="{izz:.6g}"/>'
        "</inertial>\n"
    )


_ROBOT_NAME = re.compile(r"[A-Za-z0-9_.-]+")


def cart_pole_urdf(geometry: CartPoleGeometry | None = None, name: str = "cart_pendulum") -> str:
    """URDF text of the cart-pendulum.

    Parameters
    ----------
    geometry : CartPoleGeometry, optional
        Lengths [m] and masses [kg]; defaults to the paper's rig.
    name : str
        Robot name (Rerun puts the model under entity ``/<name>``): letters, digits, ``_``,
        ``-`` and ``.``, so that it is an attribute and an entity path as written (checked here
        instead of escaped: ``xml.sax.saxutils`` imports ``urllib.request``, 20 ms of each
        logged run's start).

    Returns
    -------
    str
        A URDF with links ``world`` (rail and end stops), ``cart`` (box) and ``pole`` (uniform
        cylinder of full length ``pole_length_m`` from the pivot), joints ``slider``
        (prismatic, x, limits ``+-rail_half_travel_m``) and ``hinge`` (continuous, axis -y).
    """
    if not isinstance(name, str) or _ROBOT_NAME.fullmatch(name) is None:
        raise ConfigError("name", "a robot name of letters, digits, '_', '-' and '.'", name)
    g = geometry if geometry is not None else CartPoleGeometry()
    cx, cy, cz = g.cart_size_m
    half = g.rail_half_travel_m
    rail_y, rail_z = RAIL_SECTION_M
    rail_len = 2.0 * (half + 0.5 * cx + STOP_THICKNESS_M)
    rail_zc = -0.5 * cz - 0.5 * rail_z
    stop_x = half + 0.5 * cx + 0.5 * STOP_THICKNESS_M
    stop_h = cz + rail_z
    stop_zc = rail_zc - 0.5 * rail_z + 0.5 * stop_h
    stop_size = (STOP_THICKNESS_M, 2.0 * rail_y, stop_h)
    L, r = g.pole_length_m, g.pole_radius_m
    px, py, pz = g.pivot_offset_m
    m_c, m_p = g.cart_mass_kg, g.pole_mass_kg
    rod_i = m_p * L * L / 12.0
    return (
        '<?xml version="1.0"?>\n'
        f'<robot name="{name}">\n'
        '  <link name="world">\n'
        + _box_visual("rail", (0, 0, rail_zc), (rail_len, rail_y, rail_z), "rail")
        + _box_visual("stop_neg", (-stop_x, 0, stop_zc), stop_size, "stop")
        + _box_visual("stop_pos", (stop_x, 0, stop_zc), stop_size, "stop")
        + "  </link>\n"
        '  <link name="cart">\n'
        + _box_visual("cart", (0, 0, 0), (cx, cy, cz), "cart")
        + _inertial(m_c, (0, 0, 0), m_c * (cy**2 + cz**2) / 12, m_c * (cx**2 + cz**2) / 12,
                    m_c * (cx**2 + cy**2) / 12)
        + "  </link>\n"
        '  <link name="pole">\n'
        f'    <visual name="pole"><origin xyz="0 0 {L / 2:.6g}" rpy="0 0 0"/>'
        f'<geometry><cylinder radius="{r:.6g}" length="{L:.6g}"/></geometry>'
        f"{_material('pole')}</visual>\n"
        + _inertial(m_p, (0, 0, L / 2), rod_i, rod_i, 0.5 * m_p * r * r)
        + "  </link>\n"
        '  <joint name="slider" type="prismatic">\n'
        '    <parent link="world"/><child link="cart"/>\n'
        '    <origin xyz="0 0 0" rpy="0 0 0"/><axis xyz="1 0 0"/>\n'
        f'    <limit lower="{-half:.6g}" upper="{half:.6g}" effort="1000" velocity="100"/>\n'
        "  </joint>\n"
        '  <joint name="hinge" type="continuous">\n'
        '    <parent link="cart"/><child link="pole"/>\n'
        f'    <origin xyz="{_fmt(px, py, pz)}" rpy="0 0 0"/><axis xyz="0 -1 0"/>\n'
        "  </joint>\n"
        "</robot>\n"
    )


@functools.lru_cache(maxsize=16)  # a run's start compiled its model a second time for it
def geometry_from_mjcf(xml: str) -> CartPoleGeometry:
    """The :class:`~ftsmc.io.CartPoleGeometry` of an MJCF cart-pendulum, read from the model
    MuJoCo compiles from it (so the URDF and the 3D scene draw what was simulated).

    Uses the names of ``models/cart_pendulum.xml``: joint ``slider`` (its range is the travel
    between the end stops; without limits, the rail geom's half-length less half the cart),
    geoms ``cart`` (box) and ``pole`` (cylinder), body ``pole`` (its position in the cart
    frame is the hinge) and the body masses.
    """
    import mujoco  # noqa: PLC0415 - only runs that simulate MuJoCo pay for the import

    m = mujoco.MjModel.from_xml_string(xml)
    slider = m.joint("slider").id
    cart_half = [float(v) for v in m.geom("cart").size]
    if m.jnt_limited[slider]:
        half_travel = float(m.jnt_range[slider, 1])
    else:
        half_travel = float(m.geom("rail").size[1]) - cart_half[0]
    pole = m.geom("pole")
    return CartPoleGeometry(
        pole_length_m=2.0 * float(pole.size[1]),
        rail_half_travel_m=half_travel,
        cart_size_m=tuple(2.0 * v for v in cart_half),
        pole_radius_m=float(pole.size[0]),
        pivot_offset_m=tuple(float(v) for v in m.body("pole").pos),
        cart_mass_kg=float(m.body("cart").mass[0]),
        pole_mass_kg=float(m.body("pole").mass[0]),
    )
