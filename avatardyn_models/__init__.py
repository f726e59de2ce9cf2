"""Everything learned or rendered as Gaussians: renderer, GGD, DTG, dynamize, metrics."""
