"""The forms of the one FTSMC law, timed in one process (docs/architecture.md, "Each law written
once"): the Remark 3 step of ``ftsmc/ftsmc_step.py``

* on floats, as :class:`ftsmc.laws.Remark3` runs it (the copy with the namespace calls inlined,
  :mod:`ftsmc.scalar_form`);
* on floats, the function as written with ``xp = SCALAR`` (each ``xp.where`` a Python call);
* on numpy arrays at N = 1 (:class:`ftsmc.batch.BatchFTSMC`): numpy over arrays for one run;
* on numpy arrays at N = 256 (the batch engine's size), per period for all 256;

and the swing-up supervisor's step (``ftsmc/swingup_step.py``, float copy) along a 6 s
``swingup`` run (swing, catch, balance), per call.

    python scripts/law_forms_bench.py [--steps 4000] [--rounds 5]

Prints the median [us] of each form per call, best of ``rounds`` (on a shared machine the best
round is the least disturbed), and each against the first. Also the time to compile the float
copy (paid once per process, at import).
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import ftsmc.envs
from ftsmc import ftsmc_step as written_once
from ftsmc.batch import BatchFTSMC
from ftsmc.factory import make_controller
from ftsmc.gains import paper_gains
from ftsmc.law_ops import SCALAR
from ftsmc.scalar_form import specialise_for_floats


def _median_us(call, arguments) -> float:
    clock = time.perf_counter_ns
    samples = []
    for args in arguments:
        t0 = clock()
        call(*args)
        samples.append(clock() - t0)
    return float(np.median(samples)) / 1e3


def _supervisor_form():
    from ftsmc.experiment import runner, scenarios

    built = scenarios.build(scenarios.load_scenario("swingup"), duration_s=6.0, seed=0)
    result = runner.run_closed_loop(built.env, built.controller, built.reference,
                                    state_keys=built.state_keys, duration_s=6.0,
                                    nominal_model=built.nominal_model)
    rows = np.column_stack([result[c] for c in ("t", "theta", "theta_dot", "x", "x_dot",
                                                "ref", "ref_dot", "ref_ddot")]).tolist()
    supervisor = built.controller

    def step(*row):
        if row[0] == 0.0:
            supervisor.reset()
        supervisor.compute_cart_pole(*row)

    return step, rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=4000)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args(argv)
    env = ftsmc.envs.make("pendulum", duration_s=1.0)

    def law():
        return make_controller("remark3", env.model, env, gains=paper_gains("pendulum"))

    states = np.random.default_rng(1).uniform(-0.5, 0.5, (args.steps, 2)).tolist()
    scalar_args = [(k * 1e-3, x1, x2, 0.1, 0.0, 0.0) for k, (x1, x2) in enumerate(states)]
    written = law()
    k = written.law_constants()
    state = [(0.0, written.chi_hat, written.phi_hat, math.nan, math.nan, 0.0, 0.0)]

    def as_written(t, x1, x2, r, r_dot, r_ddot):
        state[0] = written_once.ftsmc_step(SCALAR, k, state[0], t, x1, x2, r, r_dot,
                                           r_ddot)[3]

    forms = {"floats, inlined copy (Remark3.compute)": (law().compute, scalar_args),
             "floats, as written with SCALAR": (as_written, scalar_args)}
    for n in (1, 256):
        batch = BatchFTSMC([law() for _ in range(n)])
        forms[f"numpy arrays, N = {n} (BatchFTSMC.compute)"] = (
            batch.compute, [(t, np.full(n, x1), np.full(n, x2), r, rd, rdd)
                            for t, x1, x2, r, rd, rdd in scalar_args[:1000]])
    forms["supervisor on floats, along a swingup run"] = _supervisor_form()
    best = {name: math.inf for name in forms}
    for _ in range(args.rounds):
        for name, (call, arguments) in forms.items():
            best[name] = min(best[name], _median_us(call, arguments))
    first = next(iter(best.values()))
    for name, us in best.items():
        print(f"{name:46s} {us:9.2f} us  {us / first:6.2f}x")
    t0 = time.perf_counter()
    specialise_for_floats(written_once, ("ftsmc_step",))
    print(f"{'compiling the float copy (once per process)':46s} "
          f"{(time.perf_counter() - t0) * 1e3:9.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
