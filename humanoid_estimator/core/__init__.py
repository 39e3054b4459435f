"""ROS-free estimation core: config, robot model, measurements, estimators.

There is no ROS 2 code in here: this package depends on numpy, scipy and Pinocchio only, so the
node, the bag-replay harness and the tests all run the same estimator.
"""
