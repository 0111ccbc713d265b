"""``wheelleg sysid``: the robot as built, identified from its own CAN logs (docs/sysid.md)."""
