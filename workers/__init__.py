"""Ray actors for the bges service: rollout workers, the worker pool and the master."""
