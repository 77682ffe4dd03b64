"""The loop's blocks: actuators, reference filters, the AATC / CATC laws, the LQR baseline."""
