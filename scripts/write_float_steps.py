"""Write the float copies of the steps written once (``ftsmc/ftsmc_step_floats.py``,
``ftsmc/swingup_step_floats.py``) from their sources, with the namespace calls inlined
(:func:`ftsmc.scalar_form.float_module_source`). Run it after changing ``ftsmc/ftsmc_step.py``
or ``ftsmc/swingup_step.py``; ``tests/test_law_once.py`` fails while a copy is stale.

    python scripts/write_float_steps.py
"""

from pathlib import Path

from ftsmc import ftsmc_step, swingup_step
from ftsmc.scalar_form import float_module_source

ROOT = Path(__file__).resolve().parents[1]

for module in (ftsmc_step, swingup_step):
    name = module.__name__.rsplit(".", 1)[-1]
    path = ROOT / "ftsmc" / f"{name}_floats.py"
    path.write_text(float_module_source(module), encoding="utf-8")
    print(f"wrote {path.relative_to(ROOT)}")
