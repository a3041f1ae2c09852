"""dwl: Demonstration Weight Learning (Argall, Browning and Veloso, ICRA 2009).

A simulated unicycle robot learns to drive a racetrack from demonstration data
of several sources of unequal reliability, and learns how much to trust each
source from its own practice runs.
"""

__version__ = "0.1.0"
