"""What to fly: mission files, reference trajectories, and how a run is judged."""
