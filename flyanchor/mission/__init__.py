"""The mission: the whole stack on a robot rig (simulated or real)."""
