"""The ``atcbias`` command line: the composition root that wires the estimator, the simulator, the API and the
workers into one program. Nothing imports this package (``api``, ``worker`` and ``atcbias`` sit below it)."""
