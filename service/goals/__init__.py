"""Goals: states, checks, plans, reference messages, the pipeline, the goal log, owners, reconciliation."""
