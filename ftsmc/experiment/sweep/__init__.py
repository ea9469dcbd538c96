"""``ftsmc sweep SPEC.toml``: Monte Carlo and grid studies of any scenario.

A spec (TOML, see ``docs/sweeps.md`` and ``examples/sweeps/``) names a scenario, the parameters
to vary (any scenario key: plant uncertainty, disturbance families and amplitudes, sensor noise
and delay, initial conditions, gains), the controllers to compare and what counts as success.
Every run is a scenario plus ``--set`` overrides and a seed, all derived from the spec alone:

* run ``i``'s seed is ``SeedSequence(spec_seed, spawn_key=(i,)).generate_state(1)[0]`` and its
  Monte Carlo draws come from ``default_rng(SeedSequence(spec_seed, spawn_key=(i, 1)))``, so a
  run does not depend on any other (more samples leave the first ones unchanged);
* each row records the overrides and the exact command, ``ftsmc run SCENARIO --seed N
  [--duration D] --set key=value ...``, that reproduces it bit for bit.

Runs go in tasks of ``batch_size`` to an executor (:mod:`ftsmc.experiment.executors`); in a task the
runs the batch engine can take (MuJoCo rig, FTSMC law or supervisor) run as one batch
(`batch_runner`), bit for bit the scalar runner, the others one by one. Finished
rows are appended to ``results.jsonl`` as tasks complete; a restarted sweep skips the run ids
already there. At the end ``results.csv`` (one row per run: every parameter and metric),
``summary.csv``/``summary.json`` (per controller: success rate, median and p95 of each metric)
and the plots are written.

The package has one module per job: :mod:`.spec` (the TOML spec), :mod:`.plan` (seeds, draws,
the runs and their commands), :mod:`.execute` (tasks, the resumable log, :func:`run_sweep`),
:mod:`.tables` (success, CSV/Parquet, summary) and :mod:`.plots`; the command line is
:mod:`ftsmc.cli.sweep`.
"""

from ftsmc.experiment.sweep.execute import (
    SweepResult,
    batch_form_notes,
    read_log,
    run_sweep,
    run_task,
)
from ftsmc.experiment.sweep.plan import (
    RunSpec,
    command_line,
    n_samples,
    parameter_columns,
    plan_runs,
    run_seed,
)
from ftsmc.experiment.sweep.plots import plot_results, separating_parameters
from ftsmc.experiment.sweep.spec import (
    DEFAULT_SUCCESS,
    FAMILY_AMPLITUDE,
    Condition,
    Parameter,
    SweepSpec,
    _parameter,  # noqa: F401 - the tuner parses its search space with it
    load_spec,
    parse_condition,
    toml_value,
)
from ftsmc.experiment.sweep.tables import (
    column,
    evaluate_success,
    format_summary,
    read_table,
    summarise_rows,
    wilson_interval,
    write_table,
)

__all__ = ["DEFAULT_SUCCESS", "FAMILY_AMPLITUDE", "Condition", "Parameter", "RunSpec",
           "SweepResult", "SweepSpec", "batch_form_notes", "column", "command_line",
           "evaluate_success", "format_summary", "load_spec", "n_samples", "parameter_columns",
           "parse_condition", "plan_runs", "plot_results", "read_log", "read_table",
           "run_seed", "run_sweep", "run_task", "separating_parameters", "summarise_rows",
           "toml_value", "wilson_interval", "write_table"]
