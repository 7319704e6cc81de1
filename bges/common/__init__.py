"""Pieces both families share: the run configuration's keys, per-iteration records and the
run log, checkpoints, optimisers, β schedules, running observation statistics, and the
service protocol (tasks and their typed results, :mod:`bges.common.tasks`)."""
