"""deburr: learning-guided force-feedback MPC for robotic deburring (simulated)."""

import os as _os

# Idle OpenMP worker threads of the native libraries compete with the control loop on a small
# machine; the OCP itself runs single-threaded (see deburr.ocp.builder). One thread unless the user
# says otherwise; PyTorch sets its own thread count where the prior trains and samples.
_os.environ.setdefault("OMP_NUM_THREADS", "1")

__version__ = "0.1.0"
