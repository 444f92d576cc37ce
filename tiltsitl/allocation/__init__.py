"""From the wanted wrench to rotor commands: the effectiveness map and the allocators."""
