"""Pieces both families share: the run configuration's keys, per-iteration records and the
run log, checkpoints, optimisers, β schedules and running observation statistics."""
