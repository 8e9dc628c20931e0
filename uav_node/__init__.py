"""UAV front-end: nonlinear plant, actuators, clock-driven sensors, actuator buffer Ba."""
