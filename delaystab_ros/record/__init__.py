"""The run record: a run folder or a bag, written, read and recomputed in one place."""
