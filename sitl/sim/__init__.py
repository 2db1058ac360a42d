"""The simulator: scenarios, the simulated world, radio network and autopilots, run in
lockstep or in real time."""
