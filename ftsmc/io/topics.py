"""Which logged field goes to which topic: the one mapping every logger and viewer shares.

Rows arrive as flat float vectors aligned with a list of field names. They are logged as
``sensor_msgs/msg/JointState`` messages, because that is the message type that both Rerun's
MCAP importer and Foxglove plot without any project code: Rerun turns the ``position``,
``velocity`` and ``effort`` arrays of topic ``T`` into scalar series at entity paths
``T/position``, ``T/velocity`` and ``T/effort``, one series per entry of ``name``.

===================  ======================================  ================================
topic                name                                    arrays
===================  ======================================  ================================
``/joint_states``    ``slider``, ``hinge`` (cart-pole only)  position (x, theta), velocity
                                                             (x_dot, theta_dot), effort
                                                             (force_n, 0: the hinge is free)
``/controller``      every field but ``t``, in row order     position = the values
===================  ======================================  ================================

``/controller/state`` (``ftsmc_msgs/msg/ControllerState``, its ``ros2msg`` definition written
into the log: a header and one ``float64`` field per logged field, named after it) carries the
same values as ``/controller`` with their names in the schema, for tools that plot message
fields by path (Foxglove: ``/controller/state.e1``) or decode by type (rosbags, ``ros2 bag``).
Rerun's importer plots only standard message types, which is why ``/controller`` stays a
JointState.

``/controller`` is the whole row in one message: the state, the reference, the controller
internals, the command, the model-vs-engine ``theta_ddot`` and the lumped disturbance, and
any field the runner adds. One topic, not one per figure, because Rerun's viewer spawns at
most 8 time-series views on its own and picks which ones in no fixed order: with two
JointState topics (6 series entities, ``velocity`` and ``effort`` of ``/controller`` being
empty) plain ``rerun RUN.mcap`` always shows all of them, the joint plots included. The
project's blueprint (:mod:`ftsmc.io.blueprint`) splits ``/controller/position`` into the
paper's figures by hiding series per view (``SeriesLines.visible_series``).

The MCAP log, the live Rerun sink and the blueprint use these topic names as entity paths, so
one blueprint serves all three.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

__all__ = [
    "CART_POLE_FRAMES",
    "CONTROLLER_STATE_SCHEMA",
    "CONTROLLER_STATE_TOPIC",
    "CONTROLLER_TOPIC",
    "EVENTS_TOPIC",
    "FORCE_ENTITY",
    "JOINT_NAMES",
    "JOINT_STATES_TOPIC",
    "JointStateTopic",
    "METRICS_TOPIC",
    "PHASE_E_ENTITY",
    "PHASE_S_ENTITY",
    "THETA_WRAPPED_ENTITY",
    "ROBOT_DESCRIPTION_TOPIC",
    "ROBOT_NAME",
    "TF_TOPIC",
    "is_cart_pole",
    "plan_topics",
    "qos_profile_yaml",
    "ros_field_names",
]

#: URDF joint names of the cart slider and the pole hinge (the MJCF joint names).
JOINT_NAMES: tuple[str, str] = ("slider", "hinge")
#: ``/tf`` frame pairs (parent, child): the URDF links.
CART_POLE_FRAMES: tuple[tuple[str, str], ...] = (("world", "cart"), ("cart", "pole"))
#: URDF robot name; Rerun puts the model's geometry under entity ``/<ROBOT_NAME>``.
ROBOT_NAME = "cart_pendulum"
JOINT_STATES_TOPIC = "/joint_states"
CONTROLLER_TOPIC = "/controller"
CONTROLLER_STATE_TOPIC = "/controller/state"
#: Schema name of ``/controller/state`` (its definition depends on the fields of the run).
CONTROLLER_STATE_SCHEMA = "ftsmc_msgs/msg/ControllerState"
TF_TOPIC = "/tf"
ROBOT_DESCRIPTION_TOPIC = "/robot_description"
EVENTS_TOPIC = "/events"
METRICS_TOPIC = "/metrics"
#: Entities only the Rerun side has (no MCAP topic): force arrow and phase portraits.
FORCE_ENTITY = "/force"
PHASE_E_ENTITY = "/phase/e1_e2"
PHASE_S_ENTITY = "/phase/s_sdot"
#: ``theta`` wrapped to (-pi, pi] for display (Rerun only; the raw angle is on ``/controller``).
THETA_WRAPPED_ENTITY = "/display/theta_wrapped"

#: A field name, or a constant logged in its place.
Source = str | float


@dataclass(frozen=True)
class JointStateTopic:
    """One ``sensor_msgs/msg/JointState`` topic and where its arrays come from.

    ``position``, ``velocity`` and ``effort`` each name one source per entry of ``names``
    (a field name, or a float constant), or are empty (the array is logged empty).
    """

    topic: str
    names: tuple[str, ...]
    position: tuple[Source, ...]
    velocity: tuple[Source, ...] = ()
    effort: tuple[Source, ...] = ()

    def arrays(self) -> dict[str, tuple[Source, ...]]:
        """The non-empty arrays, ``{"position": ..., "velocity": ..., "effort": ...}``."""
        return {
            k: v
            for k, v in (
                ("position", self.position),
                ("velocity", self.velocity),
                ("effort", self.effort),
            )
            if v
        }


def is_cart_pole(fields: Sequence[str]) -> bool:
    """Whether the fields are those of a cart-pendulum run (``theta`` and ``x`` logged)."""
    return "theta" in fields and "x" in fields


def plan_topics(fields: Sequence[str]) -> list[JointStateTopic]:
    """The JointState topics for a run that logs ``fields`` (``fields[0] == "t"``)."""
    if not fields or fields[0] != "t":
        raise ValueError(f"fields must start with 't', got {list(fields[:1])}")
    if len(set(fields)) != len(fields):
        raise ValueError(f"field names must be unique, got {list(fields)}")
    topics: list[JointStateTopic] = []
    if is_cart_pole(fields):
        missing = [f for f in ("theta_dot", "x_dot", "force_n") if f not in fields]
        topics.append(
            JointStateTopic(
                JOINT_STATES_TOPIC,
                JOINT_NAMES,
                ("x", "theta"),
                ("x_dot", "theta_dot") if "x_dot" not in missing else (),
                ("force_n", 0.0) if "force_n" not in missing else (),
            )
        )
    names = tuple(fields[1:])
    if names:
        topics.append(JointStateTopic(CONTROLLER_TOPIC, names, names))
    return topics


def ros_field_names(fields: Sequence[str]) -> tuple[str, ...]:
    """ROS 2 field names for ``fields``, one each, in order.

    ROS 2 requires ``[a-z][a-z0-9_]*`` with no ``__`` and no trailing ``_``: other characters
    become ``_``, upper case is lowered, a leading digit gets an ``f`` in front, and a name
    that collides with an earlier one gets ``_2``, ``_3``... appended.
    """
    out: list[str] = []
    for f in fields:
        name = re.sub(r"[^a-z0-9_]", "_", f.lower())
        name = re.sub(r"_+", "_", name).strip("_") or "field"
        if not name[0].isalpha():
            name = "f" + name
        base, k = name, 2
        while name in out:
            name, k = f"{base}_{k}", k + 1
        out.append(name)
    return tuple(out)


#: "Infinite" duration of a QoS policy as rosbag2 writes it (RMW_DURATION_INFINITE).
_INFINITE = "{sec: 9223372036, nsec: 854775807}"


def qos_profile_yaml(*, latched: bool = False, depth: int = 10) -> str:
    """The ``offered_qos_profiles`` channel metadata rosbag2 writes, for one publisher.

    Reliable, keep-last ``depth``, automatic liveliness, no deadline or lifespan; durability
    volatile, or transient-local for a ``latched`` topic (``/robot_description``: a late
    subscriber of ``ros2 bag play`` still gets the URDF). Policies are the integer RMW enums
    (history 1 keep-last, reliability 1 reliable, durability 1 transient-local / 2 volatile,
    liveliness 1 automatic), which the Humble and Jazzy readers both accept.
    """
    return (
        f"- history: 1\n  depth: {int(depth)}\n  reliability: 1\n"
        f"  durability: {1 if latched else 2}\n"
        f"  deadline: {_INFINITE}\n  lifespan: {_INFINITE}\n  liveliness: 1\n"
        f"  liveliness_lease_duration: {_INFINITE}\n"
        "  avoid_ros_namespace_conventions: false\n"
    )
