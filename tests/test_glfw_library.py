"""ftsmc.cli.glfw_library: the command line names the glfw wheel's library, so importing
MuJoCo in an ``ftsmc`` process starts no probing subprocess."""

import os
import subprocess
import sys

import pytest

from ftsmc.cli.glfw_library import bundled_glfw_library, name_bundled_glfw

BUNDLED = bundled_glfw_library({})


@pytest.mark.skipif(BUNDLED is None, reason="this glfw install ships no libglfw.so")
def test_the_bundled_library_is_the_wheels_x11_one_unless_the_variant_says_wayland():
    assert BUNDLED.endswith(os.path.join("glfw", "x11", "libglfw.so")) and os.path.isfile(BUNDLED)
    wayland = bundled_glfw_library({"XDG_SESSION_TYPE": "wayland"})
    assert wayland is None or wayland.endswith(os.path.join("glfw", "wayland", "libglfw.so"))
    assert bundled_glfw_library({"XDG_SESSION_TYPE": "wayland",
                                 "PYGLFW_LIBRARY_VARIANT": "x11"}) == BUNDLED


@pytest.mark.skipif(BUNDLED is None, reason="this glfw install ships no libglfw.so")
def test_a_library_the_user_named_is_kept(monkeypatch):
    mine = {"PYGLFW_LIBRARY": "/opt/my/libglfw.so.3"}
    assert name_bundled_glfw(mine) is None and mine == {"PYGLFW_LIBRARY": "/opt/my/libglfw.so.3"}
    monkeypatch.delitem(sys.modules, "glfw", raising=False)
    unset: dict[str, str] = {}
    assert name_bundled_glfw(unset) == BUNDLED and unset == {"PYGLFW_LIBRARY": BUNDLED}


PROBE = """
import subprocess, sys
probes = []
class Counting(subprocess.Popen):
    def __init__(self, args, *rest, **kw):
        if any("glfwGetVersion" in str(a) for a in args):
            probes.append(args)
        super().__init__(args, *rest, **kw)
subprocess.Popen = Counting
{call}
import glfw.library
print(len(probes), glfw.library.glfw._name)
"""


@pytest.mark.skipif(BUNDLED is None, reason="this glfw install ships no libglfw.so")
def test_an_ftsmc_process_imports_mujoco_without_probing_glfw_and_a_plain_one_probes(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != "PYGLFW_LIBRARY"}
    cli = PROBE.format(call=(
        "from ftsmc.cli.main import main\n"
        f"main(['run', 'swingup', '--duration', '0.01', '--no-log', '--no-progress', "
        f"'--out', {str(tmp_path / 'out')!r}])"))
    out = subprocess.run([sys.executable, "-c", cli], env=env, capture_output=True, text=True,
                         check=True).stdout.splitlines()[-1]
    assert out == f"0 {BUNDLED}"
    plain = PROBE.format(call="import mujoco")
    probes, loaded = subprocess.run([sys.executable, "-c", plain], env=env, capture_output=True,
                                    text=True, check=True).stdout.split()
    assert int(probes) >= 1 and (loaded.endswith(".so") or ".so." in loaded)  # its own search
