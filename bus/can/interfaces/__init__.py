"""python-can interface plug-ins (``zenoh_can``), importing nothing of ours but ``contract``."""
