"""One closed loop and its metrics, and the plant and controller a configuration builds for it."""
