"""The shell around the pure core: one module per command, each a plain function with
keyword-only options that the CLI (:mod:`pumpdiag_cli.cli.app`) calls after parsing.

- :mod:`.simulate`, :mod:`.train_svm`, :mod:`.diagnose`, :mod:`.sweep_alpha`,
  :mod:`.sweep`, :mod:`.calibrate`, :mod:`.compare`, :mod:`.reproduce`: the commands of the
  same names (``sweep-alpha`` is the α_p fast path, ``sweep`` any config key);
- :mod:`.two_fault`, :mod:`.unknown`: the two-fault and unknown-fault scenarios of
  ``diagnose`` and ``reproduce``;
- :mod:`.severity`: severity.csv, the prognosis tables and figures of ``diagnose``, and
  reproduce's severity section;
- :mod:`.common`: the log callback and the SVM models every diagnosing command needs.

Files go through :mod:`pumpdiag_cli.io`; every chunked run through :mod:`pumpdiag_cli.sweeps.engine`.
"""
