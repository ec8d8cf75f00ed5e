"""vtube_baselines: the comparison laws (CBF-QP, ORCA), an optional extra with its own
dependencies (quadprog, pyrvo), registered through the ``vtube.laws`` entry points."""
