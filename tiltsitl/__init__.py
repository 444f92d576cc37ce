"""tiltsitl: software-in-the-loop simulator of an omnidirectional quadrotor with tiltable rotors."""

__version__ = "0.1.0"
