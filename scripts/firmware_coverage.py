"""Line and branch coverage of the firmware's portable core (firmware/core) by the tests that
drive it directly: tests/test_firmware_core.py and the C-core tests of
tests/test_protocol_vectors.py, on a --coverage build of fw-vectors (gcc, gcov).

    python scripts/firmware_coverage.py          # prints one line per file, then the total
    python scripts/firmware_coverage.py --lines  # also the lines never run
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FIRMWARE = ROOT / "firmware"
CORE = ("core/proto.c", "core/stops.c", "core/device.c")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lines", action="store_true", help="list the lines never run")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        exe = Path(tmp) / "fw-vectors"
        subprocess.run(["cc", "-std=c11", "-O0", "--coverage", "-o", str(exe), *CORE,
                        "host/vectors.c", "-lm"], cwd=FIRMWARE, check=True)
        env = {**os.environ, "FTSMC_FW_VECTORS": str(exe)}
        subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-n",
                        "0", "tests/test_firmware_core.py", "tests/test_protocol_vectors.py",
                        "-k", "core"], cwd=ROOT, env=env, check=True, stdout=subprocess.DEVNULL)
        total = [0, 0, 0, 0]
        for source in CORE:
            stem = Path(source).stem
            out = subprocess.run(["gcov", "-b", "-o", str(Path(tmp) / f"fw-vectors-{stem}.gcda"),
                                  source], cwd=FIRMWARE, capture_output=True, text=True).stdout
            block = out.split(f"File '{source}'", 1)[1]
            lines = re.search(r"Lines executed:([\d.]+)% of (\d+)", block)
            taken = re.search(r"Taken at least once:([\d.]+)% of (\d+)", block)
            ln, lt = float(lines[1]), int(lines[2])
            bn, bt = float(taken[1]), int(taken[2])
            total[0] += round(ln * lt / 100)
            total[1] += lt
            total[2] += round(bn * bt / 100)
            total[3] += bt
            for stale in FIRMWARE.glob("*.gcov"):  # gcov writes next to the sources
                if args.lines and stale.name == f"{Path(source).name}.gcov":
                    continue
                stale.unlink()
            print(f"{source}: lines {ln:.1f} % of {lt}, branches taken {bn:.1f} % of {bt}")
            if args.lines:
                gcov = (FIRMWARE / f"{Path(source).name}.gcov").read_text()
                for line in gcov.splitlines():
                    if line.strip().startswith("#####"):
                        print("   ", line.strip())
                (FIRMWARE / f"{Path(source).name}.gcov").unlink()
        print(f"core: lines {100 * total[0] / total[1]:.1f} % of {total[1]}, branches taken "
              f"{100 * total[2] / total[3]:.1f} % of {total[3]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
