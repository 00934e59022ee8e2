"""jaxnav: learned obstacle avoidance for drones from depth sequences, on JAX and MuJoCo MJX."""

__version__ = "0.1.0"
