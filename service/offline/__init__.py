"""Offline use of a bundle on a recording: `wrench estimate` (the estimates as a table) and `wrench eval` (scores).

Both run the bundle's estimator through the same interface the service uses (`Estimator.estimate` on a batch; a
stateful estimator gets a fresh session per episode) and the same contact-model stage, so an offline number is
the number the service would answer for the same samples.
"""
