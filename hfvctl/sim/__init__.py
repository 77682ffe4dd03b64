"""Simulation: tracing into CasADi, integration, the engine entry, scenarios, disturbances,
metrics."""
