"""The ROS 2 skin around the core: the estimator node, message conversion, player and recorder.

Importing this package caps OpenBLAS at one thread (unless the environment already sets
``OPENBLAS_NUM_THREADS``): scipy loads its own OpenBLAS, whose idle worker threads spin a core
and starve a 1 kHz callback loop. It must happen before numpy or scipy are imported, so the
node's entry point imports this package first.
"""

import os

os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
