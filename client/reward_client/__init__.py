"""reward_client: talk to a reward-service from any RL loop (httpx + numpy, no torch).

The client and the Gymnasium wrappers land with the client issue; this package exists so the
distribution layout (server and client installable separately) is fixed from the start.
"""

__version__ = "0.1.0"
__all__ = ["__version__"]
