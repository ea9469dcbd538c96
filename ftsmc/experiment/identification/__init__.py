"""Identify the rig from its own logs: MCAP runs -> a calibrated model (``ftsmc identify``).

:mod:`.logdata` reads a log, :mod:`.parameters` says what is fitted and how it enters the model,
:mod:`.fit` fits it with ``mujoco.sysid``, :mod:`.outputs` writes the calibrated MJCF, the
hardware calibration, the scenario fragment, the JSON and the report.
"""
