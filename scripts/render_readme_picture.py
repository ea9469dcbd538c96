"""Render README's picture of the rig from a real run: the swing-up, then a frame of MuJoCo's
offscreen renderer with the pole balanced upright.

    MUJOCO_GL=egl python scripts/render_readme_picture.py            # writes docs/img/rig.png
    MUJOCO_GL=osmesa python scripts/render_readme_picture.py --out rig.png --width 1280

Headless machines need EGL or OSMesa (``scripts/install_system_deps.sh`` installs Mesa's); the
script picks EGL when MUJOCO_GL is unset. It refuses to write a frame whose pole is not upright.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: The largest |theta| [rad] the frame may show: the pole stands upright.
UPRIGHT_RAD = 0.05


def run_swingup(duration_s: float):
    """The built-in ``swingup`` scenario through the library; its plant after the run."""
    from ftsmc.experiment import run_closed_loop, scenarios

    built = scenarios.build(scenarios.load_scenario("swingup"), duration_s=duration_s)
    result = run_closed_loop(built.env, built.controller, built.reference,
                             state_keys=built.state_keys, duration_s=built.duration_s,
                             nominal_model=built.nominal_model)
    return built.env, result


def render(env, width: int, height: int, camera: str):
    """One RGB frame (height, width, 3) of the plant's current state, in the scene of
    ``models/scene.xml`` (the rig's model with floor, lights and cameras)."""
    import mujoco

    from ftsmc.mjcf_models import SCENE_XML, model_path

    scene = mujoco.MjModel.from_xml_path(str(model_path(SCENE_XML)))
    data = mujoco.MjData(scene)
    for joint in ("slider", "hinge"):  # the plant's state, joint by joint, by name
        src, dst = env.mj_model.joint(joint), scene.joint(joint)
        data.qpos[dst.qposadr[0]] = env.mj_data.qpos[src.qposadr[0]]
        data.qvel[dst.dofadr[0]] = env.mj_data.qvel[src.dofadr[0]]
    mujoco.mj_forward(scene, data)
    # The offscreen framebuffer must hold the frame (the model's default is 640x480).
    visual = scene.vis.global_
    visual.offwidth, visual.offheight = max(width, visual.offwidth), max(height, visual.offheight)
    with mujoco.Renderer(scene, height=height, width=width) as renderer:
        renderer.update_scene(data, camera=camera)
        return renderer.render()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "rig.png")
    parser.add_argument("--duration", type=float, default=10.0, help="swing-up run [s]")
    parser.add_argument("--width", type=int, default=960)
    parser.add_argument("--height", type=int, default=540)
    parser.add_argument("--camera", default="front", help="a camera of models/scene.xml")
    args = parser.parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")

    env, result = run_swingup(args.duration)
    # From upright, modulo a turn (the swing-up may come over the top either way).
    theta = math.remainder(float(result["theta"][-1]), 2 * math.pi)
    if not abs(theta) < UPRIGHT_RAD:
        print(f"render_readme_picture: the pole is not upright at the end (theta = {theta:.3f} "
              f"rad, must satisfy |theta| < {UPRIGHT_RAD}); no picture written", file=sys.stderr)
        return 1
    frame = render(env, args.width, args.height, args.camera)

    from PIL import Image

    args.out.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(frame).save(args.out, optimize=True)
    swingup_s = result.summary["swingup_time_s"]
    print(f"wrote {args.out} ({args.width}x{args.height}, MUJOCO_GL={os.environ['MUJOCO_GL']}): "
          f"t = {args.duration:g} s, theta = {theta:.4f} rad ({math.degrees(theta):.2f} deg), "
          f"x = {float(result['x'][-1]):.3f} m, swung up at {swingup_s:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
