"""The MAVLink wire layer that the SITL and the ground station share: endpoints, framing, signing, wire facts."""
