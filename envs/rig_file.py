"""The rig's MJCF file: the named elements every rig file has (:data:`RIG_ELEMENTS`), their
indices in a compiled model (:class:`RigAddresses`), the check that a file is a rig
(:func:`check_model_file`) and the values written in it (:func:`xml_defaults`).

Its own module so that :mod:`ftsmc.envs.rig_options` (which validates ``model_xml`` and takes
its defaults from the file) and :mod:`ftsmc.envs.rig_physics` (which builds the model from the
options) both use it without importing each other.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco

from ftsmc import mjcf_models as models
from ftsmc.errors import ConfigError

__all__ = ["RIG_ELEMENTS", "RigAddresses", "check_model_file", "xml_defaults"]


#: The named elements every rig MJCF has (models/cart_pendulum.xml, a calibrated rig.xml).
RIG_ELEMENTS = (("body", "cart"), ("body", "pole"), ("joint", "slider"), ("joint", "hinge"),
                ("actuator", "force"))


def check_model_file(model_xml: str) -> None:
    """Refuse, with a :class:`~ftsmc.errors.ConfigError` naming ``model_xml``, a file MuJoCo
    cannot compile or that lacks one of :data:`RIG_ELEMENTS`."""
    try:
        model = mujoco.MjModel.from_xml_path(model_xml)
    except ValueError as exc:  # MuJoCo's parse and compile errors
        raise ConfigError("model_xml", "a valid MJCF file",
                          f"{model_xml} ({' '.join(str(exc).split())[:200]})") from None
    for kind, name in RIG_ELEMENTS:
        try:
            getattr(model, kind)(name)
        except KeyError:
            raise ConfigError("model_xml", f"an MJCF with {kind} {name!r} like "
                              "models/cart_pendulum.xml", model_xml) from None


def xml_defaults(model_xml: str | None = None) -> dict[str, float]:
    """Friction, damping, force limit and rail travel written in the MJCF (default
    ``cart_pendulum.xml``); :class:`~ftsmc.envs.rig_options.RigOptions`' defaults agree with
    them."""
    m = mujoco.MjModel.from_xml_path(model_xml or str(models.model_path()))
    a = RigAddresses.of(m)
    return {
        "cart_friction_n": float(m.dof_frictionloss[a.v_x]),
        "cart_damping_ns_m": float(m.dof_damping[a.v_x]),
        "pivot_damping_nms_rad": float(m.dof_damping[a.v_theta]),
        "force_limit_n": float(m.actuator_forcerange[a.actuator, 1]),
        "rail_half_travel_m": float(m.jnt_range[a.slider_joint, 1]),
    }


@dataclass(frozen=True)
class RigAddresses:
    """Indices into ``qpos`` (``q_*``), ``qvel``/``qacc``/``qfrc_applied`` (``v_*``), bodies,
    joints and actuators of the rig's named elements (``slider``, ``hinge``, ``pole``,
    ``force``)."""

    q_x: int
    q_theta: int
    v_x: int
    v_theta: int
    slider_joint: int
    pole_body: int
    actuator: int

    @classmethod
    def of(cls, model: mujoco.MjModel) -> RigAddresses:
        slider, hinge = model.joint("slider"), model.joint("hinge")
        return cls(q_x=int(slider.qposadr[0]), q_theta=int(hinge.qposadr[0]),
                   v_x=int(slider.dofadr[0]), v_theta=int(hinge.dofadr[0]),
                   slider_joint=int(slider.id), pole_body=int(model.body("pole").id),
                   actuator=int(model.actuator("force").id))
