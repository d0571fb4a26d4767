"""Speed benchmarks. Each measures a baseline in the same process, so ratios are meaningful on noisy machines."""
