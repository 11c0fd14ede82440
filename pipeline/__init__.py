"""Impact biomechanics pipeline for falls onto force plates and floors.

Implements Shahabpoor & Pavic (2017), "Human-Structure Dynamic Interaction during
Short-Distance Free Falls". All quantities inside the package are SI (N, m, s, kg);
conversion happens at the edges (readers, CLI) and is stated in their docstrings.
"""

__version__ = "0.1.0"
