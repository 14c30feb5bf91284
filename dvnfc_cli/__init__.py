"""dvnfc: log-first replay and evaluation toolkit for multi-UAV vision-based formation control."""

__version__ = "0.1.0"
