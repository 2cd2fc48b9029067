"""What runs support: the metrics' catalogue, group statistics and verdicts (:mod:`.verdicts`).

The metric definitions are in :mod:`toolkit.metrics`, the statistical tests in :mod:`toolkit.stats`."""
