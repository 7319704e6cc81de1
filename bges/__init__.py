"""bges: Behavior-Guided Evolution Strategies (Pacchiano et al., ICML 2020).

The algorithm lives here as plain NumPy with no Ray import; ``workers`` holds the Ray
actors that move data.
"""

__version__ = "0.1.0"
