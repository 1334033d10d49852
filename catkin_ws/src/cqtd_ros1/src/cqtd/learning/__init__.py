"""Learning-based planners: dataset, trajectory representation, diffusion model, training."""
