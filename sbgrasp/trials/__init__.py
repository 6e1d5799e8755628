"""Trial runs on result records: results files, statistics, summaries, comparison and reports.

Submodules (import them directly; nothing heavy is imported here and nothing in
them imports the simulator): ``results`` (write / load / resume run
directories), ``stats`` (Wilson, McNemar, paired bootstrap), ``summary``,
``compare`` and ``report``.
"""
