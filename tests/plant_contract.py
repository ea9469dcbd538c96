"""dm_env's conformance mixin with the one deviation every plant here makes on purpose.

``dm_env.test_utils.EnvironmentTestMixin`` encodes dm_env's auto-reset convention in two tests: a
fresh environment's first ``step()`` is a reset, and a ``step()`` after ``LAST`` is one too. The
plants of this project refuse both (``ftsmc.envs.interface``, ``docs/guard.md``): such a ``step()``
raises :class:`ftsmc.envs.safety.PlantStoppedError` and sends nothing, because on hardware an
automatic reset re-arms the motor and drives the cart home. :class:`StopUntilResetMixin`
replaces those two tests with the rule that holds instead; every other check of the mixin runs
unchanged.
"""

import dm_env
import numpy as np
from dm_env import test_utils

from ftsmc.envs.safety import PlantStoppedError

#: The one-line message of a step() on a plant that was never reset.
NEVER_RESET = r"^stopped: call reset\(\) before step\(\) \(never reset\)$"


class StopUntilResetMixin(test_utils.EnvironmentTestMixin):
    """The mixin, with "step() on a fresh plant or after LAST raises until reset()"."""

    def test_step_on_fresh_environment(self):
        # dm_env: "step() on a fresh environment is a reset()". Here: refused, nothing moves.
        with self.assertRaisesRegex(PlantStoppedError, NEVER_RESET):
            self.environment.step(self.make_action())
        self.reset_environment()
        step = self.step_environment(np.zeros(1))
        self.assertIs(step.step_type, dm_env.StepType.MID)

    def test_longer_action_sequence(self):
        """The mixin's sequence, except that a ``LAST`` is followed by a refused ``step()`` and
        an explicit ``reset()`` (where dm_env expects an automatic ``FIRST``)."""
        lasts = 0
        for _ in range(2):
            step = self.reset_environment()
            for action in self.make_action_sequence():
                if step.last():
                    with self.assertRaisesRegex(PlantStoppedError, "call reset"):
                        self.environment.step(action)
                    lasts += 1
                    step = self.reset_environment()
                    continue
                step = self.step_environment(action)
                self.assertIsNot(dm_env.StepType.FIRST, step.step_type)
        self.assertGreaterEqual(lasts, 2)
