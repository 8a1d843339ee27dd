"""The service between the HTTP layer and the engine: :mod:`.service` (``RewardService``, the one
object the API talks to) and :mod:`.batching` (the generic micro-batcher it owns)."""
