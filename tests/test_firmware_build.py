"""The firmware builds (``make firmware``: firmware/Makefile) and what docs/hardware.md says of
them: the Cortex-M4 images' flash and RAM, measured here with arm-none-eabi-size, are the
figures in its table; the core compiles warning-free (-Wall -Wextra -Wconversion -Werror) for
the host, QEMU's mps2-an386 and the STM32F446 Nucleo port."""

from __future__ import annotations

import re
import subprocess

import pytest
from test_device_conformance import ROOT, build_firmware

BUILD = ROOT / "firmware" / "build"
IMAGES = {"firmware-qemu.elf": "QEMU mps2-an386", "nucleo_f446re.elf": "NUCLEO-F446RE"}


def arm_size(image: str) -> tuple[int, int]:
    """(flash, RAM) [bytes] of an image: text + data, data + bss (the stack included)."""
    out = subprocess.run(["arm-none-eabi-size", str(BUILD / image)], capture_output=True,
                         text=True, check=True).stdout.splitlines()[1].split()
    text, data, bss = (int(x) for x in out[:3])
    return text + data, data + bss


@pytest.fixture(scope="module")
def built():
    build_firmware("all")


@pytest.mark.parametrize("image", sorted(IMAGES))
def test_the_arm_images_fit_a_small_cortex_m4_and_match_the_docs(built, image):
    flash, ram = arm_size(image)
    assert flash < 32 * 1024 and ram < 16 * 1024  # the smallest STM32F4: 128 KiB / 32 KiB
    table = (ROOT / "docs" / "hardware.md").read_text()
    row = re.search(rf"^\| `{re.escape(image)}` \| {IMAGES[image]} \| ([\d ]+) \| ([\d ]+) \|",
                    table, re.M)
    assert row, f"docs/hardware.md has no size row for {image}"
    assert (int(row[1].replace(" ", "")), int(row[2].replace(" ", ""))) == (flash, ram), \
        f"docs/hardware.md: {image} is {flash} B flash, {ram} B RAM now"


def test_the_arm_images_are_cortex_m4_hard_float_executables(built):
    for image in IMAGES:
        header = subprocess.run(["arm-none-eabi-readelf", "-h", "-A", str(BUILD / image)],
                                capture_output=True, text=True, check=True).stdout
        assert "EXEC" in header and "Tag_CPU_arch: v7E-M" in header, image  # Cortex-M4
        assert "Tag_FP_arch: VFPv4-D16" in header, image
        assert "Tag_ABI_VFP_args: VFP registers" in header, image
    # the board image starts with its vector table at the flash base: stack top, reset handler
    words = (BUILD / "nucleo_f446re.bin").read_bytes()[:8]
    sp, reset = int.from_bytes(words[:4], "little"), int.from_bytes(words[4:], "little")
    assert 0x2000_0000 < sp <= 0x2002_0000 and 0x0800_0000 < reset < 0x0808_0000 and reset & 1


def test_the_core_has_no_dynamic_memory_and_no_os():
    core = " ".join(p.read_text() for p in (ROOT / "firmware" / "core").glob("*.[ch]"))
    for word in ("malloc", "calloc", "realloc", "free(", "printf", "#include <stdio.h>",
                 "#include <unistd.h>", "pthread"):
        assert word not in core, word
    includes = set(re.findall(r"#include <([\w./]+)>", core))
    assert includes <= {"stdbool.h", "stddef.h", "stdint.h", "string.h", "math.h"}, includes
