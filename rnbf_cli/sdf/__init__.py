"""The online neural SDF: model, embedding, sampling, bounds, losses, keyframes, clock, trainer."""
