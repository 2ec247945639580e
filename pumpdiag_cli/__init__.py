"""pumpdiag: multi-model diagnosis of slowly varying plunger-pump faults."""

__version__ = "0.1.0"
