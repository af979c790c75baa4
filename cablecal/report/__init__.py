"""The ``report`` command's library: one self-contained HTML page of a calibration.

:mod:`.sources` reads and checks the inputs, :mod:`.provenance`, :mod:`.accuracy` and
:mod:`.trust` build the sections from the result dicts of ``evaluate``, ``export``, ``verify``
and ``identify``, :mod:`.plots` draws the figures, :mod:`.page` renders the HTML and
:mod:`.build` is the workflow (:func:`cablecal.report.build.write_report`).
"""
