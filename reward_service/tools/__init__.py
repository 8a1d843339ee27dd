"""Offline commands over recorded episodes, run from ``reward-service`` subcommands and never by
the server: ``inspect`` reports (:mod:`.inspect_episodes`), ``relabel`` (:mod:`.relabel`) and the
episode array reader both use (:mod:`.frame_arrays`)."""
