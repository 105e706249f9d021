"""The Monospinner (Zhang, Mueller and D'Andrea): vehicle model, hover, linearization, controllability, LQR,
the closed-form saturation probability and the Monte Carlo design study."""
