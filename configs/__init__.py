"""The built-in experiment configs and dataset catalog (YAML), shipped as package data."""
