"""Bag replay: run an estimator on a recorded bag, score it against ground truth, plot it.

``run.run_bag`` is the API; ``cli`` is ``humanoid-estimator replay``; ``metrics`` and
``groundtruth`` hold the scoring; ``plots`` (matplotlib) is imported only for ``--plot``.
"""
