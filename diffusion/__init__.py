"""SVO- and ego-plan-conditioned DDPM trajectory predictor."""
