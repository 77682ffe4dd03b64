"""The vehicle: parameters, the equations of motion, the plant block, trim, the envelope."""
