"""The paper's Section IV reproduction through the library API (what ``ftsmc reproduce`` runs)::

    python scripts/reproduce.py --out runs/reproduce --duration 20
"""

import argparse
from pathlib import Path

from ftsmc.reports.reproduce import reproduce

parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
parser.add_argument("--out", default="runs/reproduce")
parser.add_argument("--duration", type=float, default=20.0, help="horizon [s]")
args = parser.parse_args()
print(reproduce(Path(args.out), duration_s=args.duration))
