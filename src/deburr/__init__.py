"""deburr: learning-guided force-feedback MPC for robotic deburring (simulated)."""
__version__ = "0.1.0"
