"""Run directories: their layout, the recorder that writes them, resume and the summary."""
