"""Map quality against ground truth: ``reward-service evaluate`` (a plain HTTP client of any
running service) scores its maps on labelled episodes, beside chance, a fixed-location prior and
synthetic weights of the same architecture. ``metrics`` holds the pure numpy measures."""
