"""vtube_bringup: running the graph: the launcher (``vtube-launch``) and the recorder
(``vtube-record``)."""
