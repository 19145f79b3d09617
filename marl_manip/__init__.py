"""marl-manip."""
