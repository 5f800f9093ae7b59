"""What a run leaves: trajectories, metrics, figures and run directories written whole or not at all."""
