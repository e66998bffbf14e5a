"""The three systems wired end to end: inspect, track, pickcell (and the demo that runs them)."""
