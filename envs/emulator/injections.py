"""The encoder glitch schedule both emulated devices share (the Python emulator's own ticks and
the firmware's simulated board, :mod:`.bridge`).

A glitch is drawn per encoder sample from a generator seeded by the sample's place in time: the
number of ticks since the first ARM once the device has been armed (the first armed tick is 1:
the ARM lands between two ticks, wherever between them), its device time before. So the
glitches of an armed run fall on the same ticks after ARM whatever number of real-time ticks
ran before it (lockstep starts at the ARM; before it the clock runs in real time, and a loaded
machine runs a different number of ticks): both devices, given the same commands, send the same
reports (``tests/test_device_conformance.py``).
"""

from __future__ import annotations

import random
from typing import Any

from .options import EmulatorOptions

__all__ = ["EncoderInjections", "glitch_jump"]


def glitch_jump(options: EmulatorOptions, tick_us: int, first_arm_us: int | None,
                period_us: int | None) -> int:
    """The pole-count jump [counts] of the sample at device time ``tick_us`` [us] (ticks of
    ``period_us``): 0, or +-``encoder_glitch_counts`` with probability
    ``encoder_glitch_rate``."""
    if not options.encoder_glitch_rate:
        return 0
    if first_arm_us is None or not period_us:
        place = f"pre:{tick_us}"
    else:
        place = f"armed:{-((first_arm_us - tick_us) // period_us)}"  # ceil: 1 at the first
    draw = random.Random(f"{options.seed}:{place}")  # a str seed hashes the same in every process
    if draw.random() >= options.encoder_glitch_rate:
        return 0
    return options.encoder_glitch_counts * draw.choice((-1, 1))


class EncoderInjections:
    """The stuck-sensor and glitch injections on one encoder sample, the same for both emulated
    devices. The device provides ``options``, ``counters``, ``period_us``, ``_first_arm_us``,
    ``_stuck`` (None until the freeze) and ``_event``."""

    def _inject(self, tick_us: int, pole: int, cart: int,
                **stuck_fields: Any) -> tuple[int, int]:
        """``(pole, cart)`` counts of the sample at ``tick_us`` after the injections;
        ``stuck_fields`` go into the freeze's record event."""
        o = self.options
        if o.stuck_sensor != "none" and self._first_arm_us is not None and \
                tick_us - self._first_arm_us >= o.stuck_after_s * 1e6:
            if self._stuck is None:
                self._stuck = (pole, cart)
                self.counters["inj_stuck"] += 1
                self._event("inject", kind="stuck", sensor=o.stuck_sensor, tick_us=tick_us,
                            **stuck_fields)
            if o.stuck_sensor == "pole":
                pole = self._stuck[0]
            else:
                cart = self._stuck[1]
        jump = glitch_jump(o, tick_us, self._first_arm_us, self.period_us)
        if jump:
            pole += jump
            self.counters["inj_glitch"] += 1
            self._event("inject", kind="glitch", counts=jump, tick_us=tick_us)
        return pole, cart
