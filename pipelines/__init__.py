"""Stages and the command line: configs, artifacts, caching, MLflow tracking, schedules."""
