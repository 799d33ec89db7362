"""LoopScope test family: a generator nobody tunes on (issue 15, deliverable 2)."""
