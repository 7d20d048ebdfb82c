"""The world: unicycle plant, RK4 integrator, actuator limits and sensor model."""
