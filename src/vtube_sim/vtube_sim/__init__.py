"""vtube simulation: mocap-like sim node, batch simulator, recorder, launcher and reports."""
