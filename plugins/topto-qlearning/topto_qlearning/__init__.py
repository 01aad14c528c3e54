"""Third-party topto plugin: the ``q-learning`` learner (see plugin.py and learner.py)."""

__version__ = "0.1.0"
