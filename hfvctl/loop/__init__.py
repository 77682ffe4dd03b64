"""The closed loop joined by signal name, and its linear stability and margins."""
