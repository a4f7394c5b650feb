"""Image → state encoders for pixel observations (metric learning, decoupled from
the flows): each maps an image to the features the GPI metric compares."""
