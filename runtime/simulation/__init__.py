"""The simulated robot: DART plant, sensor model, closed loop, metrics, the sampled-loop stability check."""
