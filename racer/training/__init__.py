"""Training loops and their configuration (used by ``python -m racer.train``)."""
