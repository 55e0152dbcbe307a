"""deburr: learning-guided force-feedback MPC for robotic deburring (simulated)."""

import os as _os

# The solver libraries spin OpenMP worker threads; on a small machine shared with the physics and
# the controller loop this produced MPC solves of seconds instead of milliseconds (measured with
# 150 QP iterations on 2 cores). One thread, unless the user says otherwise. PyTorch sets its own
# thread count where the prior samples.
_os.environ.setdefault("OMP_NUM_THREADS", "1")

__version__ = "0.1.0"
