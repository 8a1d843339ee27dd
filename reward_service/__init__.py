"""reward_service: COPL focal rewards from MineCLIP, as a library and an HTTP service."""

__version__ = "0.1.0"
