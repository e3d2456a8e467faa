"""Evaluation: pose errors, the BOP challenge's files, the evaluation run, the paper's tables.

- :mod:`kdfvote.evaluation.metrics`: bop_toolkit's pose errors (``add``, ``adi``, ``proj``, ``re``,
  ``te``, ...) and the paper's accuracy helpers;
- :mod:`kdfvote.evaluation.bop_files`: results CSV (write, read, check, merge), default detections;
- :mod:`kdfvote.evaluation.run`: :func:`~kdfvote.evaluation.run.evaluate` and ``summarize`` (the
  body of ``kdfvote eval``);
- :mod:`kdfvote.evaluation.report`: per-object accuracy tables in the paper's LM-O layout;
- :mod:`kdfvote.evaluation.toy_table`: the paper's Table I on the swab toy set.

The submodules are imported by name (``from kdfvote.evaluation import metrics``); importing this
package loads none of them.
"""
