"""sdm_core: the sequential decision making algorithms of the course notes, on simulated users."""

__version__ = "0.1.0"
