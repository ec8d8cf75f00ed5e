"""vtube tube server: publishes the latched tube and its markers."""
