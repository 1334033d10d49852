"""Simulated robots: a Go1 under CHAMP (lag, slip, noise, drift) for tests and closed-loop runs."""
