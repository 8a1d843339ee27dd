"""Labelled ViZDoom episodes: frames with per-pixel object masks, to measure maps against ground
truth (``words`` the class-name table, ``record`` the recorder, ``episodes`` reading them and
laying masks over the patch grid). ViZDoom is an extra: only ``record`` imports it, lazily."""
