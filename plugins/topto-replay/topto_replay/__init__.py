"""topto plugin: run topto's step 2 on a real robot by exchanging files (see plant.py)."""
