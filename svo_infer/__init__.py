"""svo-infer: Bayesian IRL estimation of Social Value Orientation."""
