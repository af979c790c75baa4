"""Physical identification: fit a robot config's parameters to measured (target, measured) rows.

:func:`cablecal.identify.run.identify_robot` is the ``cablecal identify`` workflow;
:mod:`.params` (parameters and priors), :mod:`.rows` (datasets), :mod:`.model` (the physics:
forward and inverse maps), :mod:`.solve` (Levenberg-Marquardt), :mod:`.workflow` (residuals,
fits, metrics), :mod:`.report` (parameter table, diagnostics, TOML) and :mod:`.run` (the
workflow) hold the pieces.
"""
