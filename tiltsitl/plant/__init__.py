"""The simulated world: rigid-body dynamics, rotors, ground and disturbances."""
