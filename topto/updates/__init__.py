"""Step 2's updates: what a run on the plant changes in the problem (DESIGN.md §2)."""
