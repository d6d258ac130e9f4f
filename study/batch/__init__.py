"""The batch pipeline: LHS samples, the study's tasks, where they run, the study folder."""
