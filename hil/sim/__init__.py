"""Physics simulation (the only owner of pybullet)."""
