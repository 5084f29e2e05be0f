"""The synthetic world: procedural motions, cameras, scenes and the observation simulator."""
