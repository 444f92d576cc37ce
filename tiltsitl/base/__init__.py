"""The bottom layer: frames and quaternions, array layouts, the parameter registry, the airframe, strict data files."""
