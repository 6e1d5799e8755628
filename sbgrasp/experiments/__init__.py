"""Results tables declared as experiment specs (``experiments/*.json``), run and rendered from their runs.

A spec (:class:`~sbgrasp.experiments.spec.ExperimentSpec`) names the runs behind one table
(protocol, overrides, detector, the weights' sha256), the comparisons planned before the runs,
and the AP models. ``sbgrasp experiments run`` runs or resumes what is missing;
``sbgrasp experiments render`` writes the table (Markdown and plots) from the runs'
``trials.jsonl`` / ``attempts.jsonl`` and AP reports, and ``--check`` fails when a committed
table differs from what its runs give.
"""
