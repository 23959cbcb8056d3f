"""Physics: contact law, rate problem, time step, parameters, schedules, packings and size
distributions. Imports nothing of jaxsinter above it (only ``jaxsinter.errors``)."""
