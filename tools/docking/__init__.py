"""Closed-loop docking: the estimator in the loop, the fast camera, Monte Carlo."""
