"""One batched task environment, two dynamics providers (the frozen NRD and the simulator)."""
